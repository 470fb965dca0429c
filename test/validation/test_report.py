"""Figures and the Markdown report of a run: titles name the parameter file and the run."""

from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation import run_validation
from qeelgs_ros.validation.report import (feedback_data, horizon_data, plot_feedback,
                                          plot_histogram, plot_horizon,
                                          plot_sampling, plot_tradeoff, run_label,
                                          tradeoff_data, write_report)
from validation_cases import DRONE


def _titles(figure):
    return [axes.get_title() for axes in figure.axes]


def test_figure_titles_name_the_parameter_file_and_the_run():
    report = run_validation(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7, paths=3000, seed=4,
                            checks=(1, 7))
    label = run_label(report, 'config/drone_altitude.yaml')
    assert label == 'config/drone_altitude.yaml: 3000 paths, seed 4'
    setup = report.setup
    figures = {
        'tradeoff': plot_tradeoff(tradeoff_data(report, paths=1000), setup, label),
        'horizon': plot_horizon(horizon_data(report, points=8), setup, label),
        'sampling': plot_sampling(report.data['sampling'], setup, label),
        'histogram': plot_histogram(report.data['histograms'], setup, label),
    }
    for name, figure in figures.items():
        titles = _titles(figure)
        assert any(title.endswith('\n' + label) for title in titles), (name, titles)
    # Without a run the title is the figure's own.
    assert all('\n' not in title for title in _titles(plot_sampling(report.data['sampling'],
                                                                    setup)))


def test_the_markdown_report_states_an_inconclusive_run(tmp_path):
    report = run_validation(Solver(Model.create(**DRONE)), q1=1e-7, p0=0.5, paths=2000,
                            seed=0, checks=(1,))
    files = write_report(report, str(tmp_path), name='tail', source='tail.yaml')
    text = open(files['report'], encoding='utf-8').read()
    assert '**INCONCLUSIVE**' in text
    assert '| INCONCLUSIVE |' in text and '| PASS |' in text
    assert f'`--paths {report.paths_needed}` would decide them' in text


def test_the_feedback_figure_is_written_with_check_8(tmp_path):
    report = run_validation(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7, paths=2000,
                            seed=0, checks=(8,))
    data = feedback_data(report, points=40)
    # Feedback lies below the open loop and above the kl floor along the whole curve.
    assert (data['feedback'] < data['open']).all()
    assert (data['kl'] <= data['feedback'] * (1 + 1e-9)).all()
    assert data['simulated'] is not None
    figure = plot_feedback(data, report.setup, run_label(report, 'drone.yaml'))
    labels = [line.get_label() for line in figure.axes[0].get_lines()]
    assert any('kl' in label for label in labels)
    dashed = [line for line in figure.axes[0].get_lines() if 'kl' in line.get_label()]
    assert dashed[0].get_linestyle() == '--'
    files = write_report(report, str(tmp_path), name='drone', source='drone.yaml')
    png = open(files['feedback'], 'rb').read()
    assert len(png) > 10_000 and png[:8] == b'\x89PNG\r\n\x1a\n'
    text = open(files['report'], encoding='utf-8').read()
    assert '](drone_feedback.png)' in text and '| 8 | feedback_energy |' in text
