"""
The one table of every parameter of the node and of ``qeelgs --params``.

Model parameters (:data:`MODEL_PARAMETERS`) describe the plant, the event and
the horizon; node parameters (:data:`NODE_PARAMETERS`) tune the node only;
execution parameters (:data:`EXECUTION_PARAMETERS`) shape the command stream of
``~/execute_plan`` and its ros2_control outputs (declared and checked by
:mod:`qeelgs_ros.node.execute`).  The
node declares its ROS parameters from this table (types, ranges, read-only
flags) and the README and ``docs/node.md`` list it (:func:`markdown_table`,
checked by a test).  A schedule's segments (``system.segments``) each have the
fields of :data:`SEGMENT_PARAMETERS`, a template expanded per segment name
(:func:`segment_parameters`) and listed once.  Nothing here imports ROS.
"""

from dataclasses import dataclass, replace
from typing import Any, Optional

from ..engine.model import MAX_STATE_DIM, MAX_STEPS

# The Validate action's path counts, from the request module alone (the checks are not loaded).
from ..validation.request import DEFAULT_PATHS, MAX_PATHS

__all__ = ['EXECUTION_PARAMETERS', 'FINAL_COMMANDS', 'MAX_PLAN_STEPS', 'MODEL_PARAMETER_NAMES',
           'MODEL_PARAMETERS', 'NODE_PARAMETERS', 'PARAMETERS', 'ParameterSpec',
           'SEGMENT_PARAMETERS', 'SEGMENT_TEMPLATE', 'TRAJECTORY_FIELDS', 'markdown_table',
           'segment_parameters', 'spec_of']

#: Default of ``max_plan_steps``: the largest plan PlanTrajectory, ExecutePlan and
#: ``qeelgs plan`` produce.
MAX_PLAN_STEPS = 1_000_000

#: Values of ``final_command``: what an execution sends when it ends.
FINAL_COMMANDS = ('zero', 'hold', 'none')
#: Values of ``trajectory_field``: the ``JointTrajectoryPoint`` field that carries the command.
TRAJECTORY_FIELDS = ('effort', 'velocities', 'accelerations', 'positions')

#: Type words of the Markdown tables.
_KIND_WORDS = {'int': 'int', 'double': 'double', 'double_array': 'double array',
               'string': 'string', 'string_array': 'string array', 'bool': 'bool'}


def _number_text(value):
    return str(value) if isinstance(value, int) else f'{value:g}'


@dataclass(frozen=True)
class ParameterSpec:
    """
    One parameter.

    Attributes
    ----------
    name : str
        Dotted name (``system.A``), as in the parameter file and on the node.
    kind : str
        ``'int'``, ``'double'``, ``'double_array'``, ``'string'``, ``'string_array'``
        or ``'bool'``.
    default : object
        Declared value; None for a required scalar (no value until the file gives one).
    description : str
        One sentence, with units.
    required : bool
        The file must give it (a missing or empty value is refused).
    minimum, maximum : int or float, optional
        Inclusive range, declared in the parameter's descriptor.
    read_only : bool
        Fixed at start-up.
    node_only : bool
        A node parameter (not part of the model).

    """

    name: str
    kind: str
    default: Any
    description: str
    required: bool = False
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    read_only: bool = False
    node_only: bool = False

    def default_text(self):
        """Return the default as the tables show it (``required`` when there is none)."""
        if self.required:
            return 'required'
        if isinstance(self.default, bool):
            return f'`{str(self.default).lower()}`'
        return f'`{self.default!r}`'

    def range_text(self):
        """Return the inclusive range as the tables show it, or an empty string."""
        if self.minimum is None and self.maximum is None:
            return ''
        return f'[{_number_text(self.minimum)}, {_number_text(self.maximum)}]'


MODEL_PARAMETERS = (
    ParameterSpec('system.state_dim', 'int', 0,
                  'State dimension n (0: inferred from system.A).', minimum=0,
                  maximum=MAX_STATE_DIM),
    ParameterSpec('system.segments', 'string_array', [],
                  'Names of the segments of a piecewise-constant plant, in time order; empty: '
                  'one constant plant (system.A ...). Each listed segment has the fields of '
                  'the segment template.'),
    ParameterSpec('system.A', 'double_array', [],
                  'Drift matrix A, n x n row-major [1/s] (empty with system.segments).', True),
    ParameterSpec('system.B', 'double_array', [],
                  'Input matrix B, n x m row-major (empty with system.segments).', True),
    ParameterSpec('system.Sigma', 'double_array', [],
                  'Diffusion covariance rate Sigma, n x n row-major, symmetric PSD (singular: '
                  'range(B) inside range(Sigma), or give system.R) [x^2/s] (empty with '
                  'system.segments).', True),
    ParameterSpec('system.R', 'double_array', [],
                  'Optional SPD effort weight R, m x m (replaces M = B^T Sigma^+ B); empty: M.'),
    ParameterSpec('event.w', 'double_array', [], 'Event normal w (n numbers, nonzero).', True),
    ParameterSpec('event.threshold', 'double', 0.0, 'Event level a in {w^T x(T) >= a}.'),
    ParameterSpec('initial_state.x0', 'double_array', [],
                  'Initial mean x0 (n numbers); empty: zeros.'),
    ParameterSpec('initial_state.P0', 'double_array', [],
                  'Optional initial covariance P0, n x n row-major, PSD; '
                  'empty: deterministic x0.'),
    ParameterSpec('horizon', 'double', None,
                  'Horizon T > 0 [s]; with system.segments optional, the sum of the durations.',
                  True),
    ParameterSpec('sample_time', 'double', 0.0,
                  'ZOH sample time dt [s], horizon/dt an integer; 0: continuous only.'),
)

#: The segment name in the template names of :data:`SEGMENT_PARAMETERS`.
SEGMENT_TEMPLATE = '<segment>'

#: The fields of each segment of ``system.segments``, as templates ``system.<segment>.<field>``.
SEGMENT_PARAMETERS = (
    ParameterSpec(f'system.{SEGMENT_TEMPLATE}.duration', 'double', None,
                  'Duration d > 0 of the segment [s].', True),
    ParameterSpec(f'system.{SEGMENT_TEMPLATE}.A', 'double_array', [],
                  'Drift matrix of the segment, as system.A.', True),
    ParameterSpec(f'system.{SEGMENT_TEMPLATE}.B', 'double_array', [],
                  'Input matrix of the segment, as system.B (the same m for every segment).',
                  True),
    ParameterSpec(f'system.{SEGMENT_TEMPLATE}.Sigma', 'double_array', [],
                  'Diffusion covariance rate of the segment, as system.Sigma.', True),
    ParameterSpec(f'system.{SEGMENT_TEMPLATE}.R', 'double_array', [],
                  'Optional effort weight of the segment, as system.R.'),
)

NODE_PARAMETERS = (
    ParameterSpec('max_plan_steps', 'int', MAX_PLAN_STEPS,
                  'Largest number of ZOH steps of a plan (PlanTrajectory, ExecutePlan, '
                  'qeelgs plan).', minimum=1, maximum=MAX_STEPS, node_only=True),
    ParameterSpec('diagnostics_period', 'double', 1.0, 'Period of the /diagnostics status [s].',
                  minimum=0.01, maximum=3600.0, read_only=True, node_only=True),
    ParameterSpec('frame_id', 'string', '',
                  'header.frame_id of the published ControlTrajectory messages.',
                  node_only=True),
    ParameterSpec('execute_publish_trajectory', 'bool', True,
                  'ExecutePlan also publishes its plan on ~/control_trajectory.', node_only=True),
    ParameterSpec('validate_paths', 'int', DEFAULT_PATHS,
                  'Simulated paths per simulation of a Validate goal that gives paths = 0.',
                  minimum=1, maximum=MAX_PATHS, node_only=True),
    ParameterSpec('validate_seed', 'int', 0, 'Random seed of a Validate goal that gives seed = 0.',
                  minimum=0, maximum=2 ** 32 - 1, node_only=True),
)

EXECUTION_PARAMETERS = (
    ParameterSpec('final_command', 'string', 'zero',
                  'Command sent once when an execution ends (success, cancel, preemption, '
                  'abort, shutdown): zero, hold (the last command again) or none.',
                  node_only=True),
    ParameterSpec('late_tolerance', 'double', 0.0,
                  'A command later than this is skipped, never sent late [s]; 0: half a step.',
                  minimum=0.0, maximum=3600.0, node_only=True),
    ParameterSpec('state_timeout', 'double', 0.0,
                  'Feedback modes of ExecutePlan: a state estimate older than this is stale and '
                  'the state is predicted instead [s]; 0: two steps.',
                  minimum=0.0, maximum=3600.0, node_only=True),
    ParameterSpec('skipped_warn_fraction', 'double', 0.01,
                  '/diagnostics warns when the last execution skipped more than this fraction '
                  'of its steps.', minimum=0.0, maximum=1.0, node_only=True),
    ParameterSpec('max_command', 'double_array', [],
                  'Optional limits |u_i| <= max_command[i] (m numbers > 0) applied to every '
                  'command; empty: no limit.', node_only=True),
    ParameterSpec('joints', 'string', '',
                  'Joint names, one per input (a list, or one comma-separated string); set: '
                  'every plan is also published on ~/joint_trajectory; empty: it is not.',
                  node_only=True),
    ParameterSpec('trajectory_field', 'string', 'effort',
                  'JointTrajectory point field of the command: effort, velocities, '
                  'accelerations or positions.', node_only=True),
)

#: Every parameter, model first.
PARAMETERS = MODEL_PARAMETERS + NODE_PARAMETERS + EXECUTION_PARAMETERS
MODEL_PARAMETER_NAMES = tuple(spec.name for spec in MODEL_PARAMETERS)
_BY_NAME = {spec.name: spec for spec in PARAMETERS}


def spec_of(name):
    """Return the :class:`ParameterSpec` called ``name``, or None."""
    return _BY_NAME.get(name)


def segment_parameters(segment):
    """Return the :data:`SEGMENT_PARAMETERS` of one segment, named ``system.<segment>.<field>``."""
    return tuple(replace(spec, name=spec.name.replace(SEGMENT_TEMPLATE, segment))
                 for spec in SEGMENT_PARAMETERS)


def markdown_table():
    """
    Return every parameter as a Markdown table (model parameters first).

    The segment template follows the model parameters, listed once.

    The README's "Parameters" section and ``docs/node.md`` contain exactly this
    table; a test compares them.
    """
    rows = ['| parameter | type | default | range | meaning |', '| --- | --- | --- | --- | --- |']
    for spec in MODEL_PARAMETERS + SEGMENT_PARAMETERS + NODE_PARAMETERS + EXECUTION_PARAMETERS:
        text = spec.description + (' Read-only.' if spec.read_only else '')
        rows.append(f'| `{spec.name}` | {_KIND_WORDS[spec.kind]} | {spec.default_text()} | '
                    f'{spec.range_text()} | {text} |')
    return '\n'.join(rows) + '\n'
