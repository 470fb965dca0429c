"""The README's closed-loop figures are what the command it shows prints."""

import os
import re
import shlex

import pytest

from qeelgs_ros.cli.main import main
from support.paths import ROOT


def section():
    """Return the text of the README's "Closed loop" section."""
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as stream:
        text = stream.read()
    start = text.index('\n## Closed loop\n')
    end = text.index('\n## ', start + 1)
    return text[start:end]


def console(text):
    """Return the command and the ``key value`` lines of the section's console block."""
    block = re.search(r'```console\n\$ (.*?)\n(.*?)```', text, re.S)
    lines = [line.split() for line in block.group(2).splitlines() if line.strip()]
    return block.group(1), dict(lines)


def printed(capsys, monkeypatch, command):
    argv = shlex.split(command)
    assert argv[0] == 'qeelgs'
    monkeypatch.chdir(ROOT)
    assert main(argv[1:]) == 0
    out = capsys.readouterr().out
    return dict(line.split(None, 1) for line in out.splitlines()[1:] if line.strip())


def test_the_console_block_is_the_commands_output(capsys, monkeypatch):
    command, shown = console(section())
    assert command.startswith('qeelgs energy --params config/drone_altitude.yaml')
    output = printed(capsys, monkeypatch, command)
    assert {'e_min', 'e_min_feedback', 'e_min_feedback_zoh', 'kl_floor',
            'feedback_ratio'} <= set(shown)
    for key, value in shown.items():
        assert output[key].strip() == value, key


def test_the_rounded_figures_are_the_printed_ones_to_their_digits(capsys, monkeypatch):
    text = section()
    command, _ = console(text)
    output = printed(capsys, monkeypatch, command)
    rows = re.findall(r'^\|[^|\n]*`(\w+)`[^|\n]*\| ([0-9.]+) \|$', text, re.M)
    assert {key for key, _ in rows} == {'e_min', 'e_min_feedback', 'e_min_feedback_zoh',
                                        'kl_floor', 'feedback_ratio'}
    for key, figure in rows:
        digits = len(figure.split('.')[1])
        assert round(float(output[key]), digits) == pytest.approx(float(figure), abs=1e-12), key
    # The sampled figure is the one at the README's sample time.
    assert 'dt = 0.1 s' in text and output['sample_time'].strip() == '0.1'
