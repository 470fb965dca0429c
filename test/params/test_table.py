"""The parameter table: its entries, and the README and docs/node.md tables made from it."""

import os

import pytest

from qeelgs_ros import validation
from qeelgs_ros.engine.model import MAX_STATE_DIM, MAX_STEPS
from qeelgs_ros.params import table
from support.paths import ROOT


def _read(*parts):
    with open(os.path.join(ROOT, *parts), encoding='utf-8') as stream:
        return stream.read()


@pytest.mark.parametrize('page', [('README.md',), ('docs', 'node.md')])
def test_documented_parameter_tables_are_the_table(page):
    text = _read(*page)
    assert table.markdown_table() in text
    # Exactly one row per parameter, no row for anything else.
    rows = [line for line in text.splitlines() if line.startswith('| `')
            and line.split('`')[1] in {spec.name for spec in table.PARAMETERS}]
    assert len(rows) == len(table.PARAMETERS)


def test_every_parameter_has_one_entry_with_a_consistent_default():
    names = [spec.name for spec in table.PARAMETERS]
    assert len(names) == len(set(names))
    for spec in table.PARAMETERS:
        assert spec.description.endswith('.'), spec.name
        assert spec.kind in ('int', 'double', 'double_array', 'string', 'string_array', 'bool')
        if spec.minimum is not None:
            assert spec.minimum <= spec.default <= spec.maximum, spec.name
        if spec.required and spec.kind == 'double':
            assert spec.default is None  # declared without a value: never a silent default
        assert table.spec_of(spec.name) is spec
    assert table.spec_of('no.such') is None


def test_limits_come_from_the_engine_and_the_validation():
    assert table.spec_of('system.state_dim').maximum == MAX_STATE_DIM
    assert table.spec_of('max_plan_steps').maximum == MAX_STEPS
    assert table.spec_of('validate_paths').default == validation.DEFAULT_PATHS
    assert table.spec_of('validate_paths').maximum == validation.MAX_PATHS
    assert [spec.name for spec in table.MODEL_PARAMETERS] == list(table.MODEL_PARAMETER_NAMES)
    assert all(spec.node_only for spec in table.NODE_PARAMETERS)
    assert not any(spec.node_only for spec in table.MODEL_PARAMETERS)
