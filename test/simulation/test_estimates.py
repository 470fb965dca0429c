"""
Estimates of a run: the binomial SE of a proportion, merged moments, histograms.

Statistical assertions use 5 standard errors (a false alarm about once in
1.7 million runs per assertion); all seeds are fixed, so a run is repeatable.
"""

import math

import numpy as np
import pytest
from qeelgs_ros import simulation as mc


def test_binomial_se_known_case():
    assert mc.binomial_se(30, 100) == pytest.approx(math.sqrt(0.3 * 0.7 / 100), rel=1e-15)
    assert mc.binomial_se(0, 10) == 0.0
    with pytest.raises(ValueError):
        mc.binomial_se(1, 0)


def test_proportion_estimate_is_the_binomial_se(drone):
    _, _, chain = drone
    paths = 3 * mc.block_paths(2) + 1000

    def every_fourth(terminal):
        return np.arange(terminal.shape[0]) % 4 == 0
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((3, 2)), paths, seed=1,
                         statistics={'quarter': every_fourth})
    estimate = result['quarter']
    assert estimate.kind == 'proportion'
    assert estimate.value == pytest.approx(0.25, abs=1e-12)
    assert estimate.se == pytest.approx(math.sqrt(0.25 * 0.75 / paths), rel=1e-12)
    assert estimate.paths == paths


def test_histogram_counts_every_path(drone):
    model, _, chain = drone
    edges = np.linspace(-0.5, 0.5, 11)
    request = mc.HistogramRequest(mc.projection(model.w), edges)
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((10, 2)), 20_000, seed=5,
                         histograms={'y': request})
    histogram = result.histograms['y']
    assert histogram.total == 20_000
    assert histogram.below > 0 and histogram.above > 0
    assert np.all(np.diff(histogram.edges) > 0)


def test_merged_block_moments_equal_the_moments_of_all_values():
    """Chan's merge of uneven blocks gives numpy's mean and sample variance of the whole."""
    rng = np.random.default_rng(12)
    blocks = [rng.normal(3.0, 2.0, size) for size in (1, 7, 256, 1000)]
    running = mc.RunningMoments()
    for block in blocks:
        running.merge(mc.BlockMoments.of(block))
    values = np.concatenate(blocks)
    estimate = running.estimate()
    assert estimate.kind == 'mean' and estimate.paths == values.size
    assert estimate.value == pytest.approx(values.mean(), rel=1e-14)
    assert estimate.se == pytest.approx(values.std(ddof=1) / math.sqrt(values.size), rel=1e-12)
    assert math.isnan(mc.RunningMoments().estimate().value)


def test_boolean_blocks_are_a_proportion():
    running = mc.RunningMoments()
    running.merge(mc.BlockMoments.of(np.array([True, False, False, True, True])))
    estimate = running.estimate()
    assert estimate.kind == 'proportion'
    assert estimate.value == pytest.approx(0.6, rel=1e-15)
    assert estimate.se == mc.binomial_se(3, 5)


def test_histograms_of_parts_add_up_to_the_histogram_of_the_whole():
    sample = np.random.default_rng(13).normal(size=1001)
    edges = np.linspace(-1.0, 1.5, 6)
    parts = mc.Histogram.empty(edges) + mc.Histogram.of(sample[:400], edges)
    parts = parts + mc.Histogram.of(sample[400:], edges)
    whole = mc.Histogram.of(sample, edges)
    assert np.array_equal(parts.counts, whole.counts)
    assert (parts.below, parts.above) == (int(np.sum(sample < -1.0)), int(np.sum(sample > 1.5)))
    assert parts.total == whole.total == sample.size
    assert np.sum(whole.density() * np.diff(edges)) == pytest.approx(
        np.mean((sample >= -1.0) & (sample <= 1.5)), rel=1e-12)
