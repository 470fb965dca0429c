"""
``qeelgs_node`` and ``qeelgs_lifecycle_node``: start a node, spin it, end cleanly on a signal.

SIGINT and SIGTERM (any number of them, at any time) end the process with
exit code 0: the first one stops every running goal through its stop path
(``node shutting down``), the executors keep spinning until each goal has
ended and its result has gone out, then everything is shut down.  rclpy's own
signal handlers are not installed (they shut the context down at once, before
a goal's result can be sent), and the heavy imports come after the handlers,
so a signal during start-up is no KeyboardInterrupt either.
"""

import gc
import math
import signal
import sys
import tempfile
import threading
import time

__all__ = ['EXECUTOR_THREADS', 'RESULT_GRACE', 'SPIN_PERIOD', 'STOP_TIMEOUT', 'lifecycle_main',
           'main', 'run']

#: Worker threads of the node's MultiThreadedExecutor: one running plan, one
#: validation, and the rest for plan requests, parameter services and the state
#: topic.  The scalar queries have their own executor (a GroupExecutor).
EXECUTOR_THREADS = 5
#: Timeout of each spin of the main loop [s]: a signal is acted on within it.
SPIN_PERIOD = 0.1
#: Longest wait for running goals to end after a signal [s] (``ros2 launch`` sends
#: SIGTERM 5 s after its SIGINT).
STOP_TIMEOUT = 3.0
#: Spinning after the last goal ended, so its result and status reach the client [s].
RESULT_GRACE = 0.3


def _init_error(error):
    text = str(error)
    for marker in (', at /', ' at /'):
        text = text.split(marker)[0]
    text = text.replace('failed to initialize rcl: ', '')
    return f'params: {text}'


def _init(args):
    """
    ``rclpy.init`` without signal handlers; mixed integer/double lists are read as doubles.

    rcl's parser refuses ``[0.5, 0, 0]``, so such a file is replaced by a
    temporary copy with those lists as doubles (see
    :func:`qeelgs_ros.params.parameter_file.rcl_compatible_copy`).  Returns the
    rewritten paths and whether any parameter file was given.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ..params.parameter_file import check_parameter_file, rcl_compatible_copy
    argv = list(sys.argv if args is None else args)
    files = [index + 1 for index in range(len(argv) - 1) if argv[index] == '--params-file']
    for index in files:  # refuse what qeelgs --params refuses, before rcl reads the file
        check_parameter_file(argv[index])
    with tempfile.TemporaryDirectory(prefix='qeelgs_params_') as directory:
        rewritten = []
        for index in files:
            copy = rcl_compatible_copy(argv[index], directory, index)
            if copy is not None:
                rewritten.append(argv[index])
                argv[index] = copy
        rclpy.init(args=argv if rewritten else args,
                   signal_handler_options=SignalHandlerOptions.NO)
    return rewritten, bool(files)


def _stop_on_signals():
    """Return an event set by SIGINT or SIGTERM (from now on, for the rest of the process)."""
    stop = threading.Event()

    def handler(signum, frame):
        stop.set()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def _spin_until(executor, condition, timeout):
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=SPIN_PERIOD)


def run(make_node, args=None, program='qeelgs_node'):
    """
    Run the node ``make_node()`` until SIGINT or SIGTERM; return the exit code (2: bad parameters).

    Parameters
    ----------
    make_node : callable
        Returns the node (:class:`QeelgsNode` or :class:`QeelgsLifecycleNode`);
        may raise :class:`ModelError`.
    args : list of str, optional
        Command line (``sys.argv`` by default).
    program : str
        Name in the error lines.

    """
    stop = _stop_on_signals()
    # Imported after the handlers: a signal during the imports is no KeyboardInterrupt.
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    from .spinning import GONE, GroupExecutor, Spinner
    from ..engine import ModelError
    from ..engine.threads import use_single_blas_thread

    # From the main thread, before any executor thread: the same kernels as offline.
    use_single_blas_thread()
    try:
        uniform, given_file = _init(args)
    except ModelError as error:  # a parameter file the reader refuses
        sys.stderr.write(f'{program}: error: {error}\n')
        return 2
    except GONE as error:  # rcl reports unreadable parameter files here
        sys.stderr.write(f'{program}: error: {_init_error(error)}\n')
        return 2
    try:
        node = make_node()
    except ModelError as error:
        hint = ''
        if error.reason == 'is required' and not given_file:
            hint = (' (give the parameters with --ros-args --params-file FILE; the file needs '
                    "a section for this node's name or /**)")
        sys.stderr.write(f'{program}: error: {error}{hint}\n')
        rclpy.try_shutdown()
        return 2
    for path in uniform:
        node.get_logger().info(f'{path}: lists mixing integers and doubles read as doubles')
    # The start-up objects (modules, the model) in the permanent generation: a full
    # collection during a stream does not walk them (one took 30 ms under load); reference
    # counting still frees them.
    gc.freeze()
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    executor.add_node(node)
    queries = GroupExecutor(node, node.query_group, node.deadline_gate)
    spinner = Spinner(queries, node, 'qeelgs-queries', callback_group=node.query_group)
    try:
        _spin_until(executor, lambda: stop.is_set() or not node.context.ok(), math.inf)
        node.stop_goals('shutdown')
        _spin_until(executor, lambda: not node.goals_running, STOP_TIMEOUT)
        _spin_until(executor, lambda: False, RESULT_GRACE)
    except GONE:
        if node.context.ok():
            raise
    finally:
        node.stop_plans(timeout=1.0)
        spinner.stop()
        queries.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _plain_node():
    from .qeelgs_node import QeelgsNode
    return QeelgsNode()


def _lifecycle_node():
    from .lifecycle_node import QeelgsLifecycleNode
    return QeelgsLifecycleNode()


def main(args=None):
    """``qeelgs_node``: the node, configured and serving from the start."""
    return run(_plain_node, args)


def lifecycle_main(args=None):
    """``qeelgs_lifecycle_node``: the lifecycle node, unconfigured until ``configure``."""
    return run(_lifecycle_node, args, 'qeelgs_lifecycle_node')


if __name__ == '__main__':
    sys.exit(main())
