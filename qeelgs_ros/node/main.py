"""``qeelgs_node``: start the node on its parameters and spin it until SIGINT or SIGTERM."""

import sys
import tempfile

import rclpy
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

from .qeelgs_node import QeelgsNode
from .spinning import GONE, spin, Spinner
from ..engine import ModelError
from ..engine.threads import use_single_blas_thread
from ..params.parameter_file import rcl_compatible_copy

__all__ = ['EXECUTOR_THREADS', 'main']

#: Worker threads of the node's MultiThreadedExecutor: one running plan, one
#: validation, and the rest for plan requests, parameter services and the state
#: topic.  The scalar queries have their own SingleThreadedExecutor.
EXECUTOR_THREADS = 5


def _init_error(error):
    text = str(error)
    for marker in (', at /', ' at /'):
        text = text.split(marker)[0]
    text = text.replace('failed to initialize rcl: ', '')
    return f'params: {text}'


def _init(args):
    """
    ``rclpy.init``; lists mixing integers and doubles in a parameter file are read as doubles.

    rcl's parser refuses ``[0.5, 0, 0]``, so such a file is replaced by a
    temporary copy with those lists as doubles (see
    :func:`qeelgs_ros.params.parameter_file.rcl_compatible_copy`).  Returns the
    rewritten paths and whether any parameter file was given.
    """
    argv = list(sys.argv if args is None else args)
    files = [index + 1 for index in range(len(argv) - 1) if argv[index] == '--params-file']
    with tempfile.TemporaryDirectory(prefix='qeelgs_params_') as directory:
        rewritten = []
        for index in files:
            copy = rcl_compatible_copy(argv[index], directory, index)
            if copy is not None:
                rewritten.append(argv[index])
                argv[index] = copy
        rclpy.init(args=argv if rewritten else args)
    return rewritten, bool(files)


def main(args=None):
    """Run the node until SIGINT or SIGTERM; return the exit code (2: bad parameters)."""
    # From the main thread, before any executor thread: the same kernels as offline.
    use_single_blas_thread()
    try:
        uniform, given_file = _init(args)
    except GONE as error:  # rcl reports unreadable parameter files here
        sys.stderr.write(f'qeelgs_node: error: {_init_error(error)}\n')
        return 2
    try:
        node = QeelgsNode()
        for path in uniform:
            node.get_logger().info(f'{path}: lists mixing integers and doubles read as doubles')
    except ModelError as error:
        hint = ''
        if error.reason == 'is required' and not given_file:
            hint = (' (give the parameters with --ros-args --params-file FILE; the file needs '
                    "a section for this node's name or /**)")
        sys.stderr.write(f'qeelgs_node: error: {error}{hint}\n')
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    executor.add_node(node)
    queries = SingleThreadedExecutor()
    queries.add_node(node.query_node)
    spinner = Spinner(queries, node.query_node, 'qeelgs-queries')
    try:
        spin(executor, node.context)
    finally:
        node.stop_plans()
        spinner.stop()
        queries.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
