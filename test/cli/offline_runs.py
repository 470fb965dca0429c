"""Running ``qeelgs`` in-process (offline subcommands and ``qeelgs query``): shared helpers."""

import json
import os

from qeelgs_ros.cli.main import main
from support.paths import ROOT

#: The shipped parameter files.
CONFIG = os.path.join(ROOT, 'config', '')
DRONE = CONFIG + 'drone_altitude.yaml'
PLANAR = CONFIG + 'planar_base.yaml'


def run(capsys, *argv):
    """Return ``(exit code, stdout, stderr)`` of ``qeelgs ARGV``."""
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv):
    """Return the one JSON object that ``qeelgs ARGV --json`` prints (it must succeed)."""
    code, out, err = run(capsys, *argv, '--json')
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])
