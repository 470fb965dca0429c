"""``qeelgs_plant``: run the simulated plant until the horizon, SIGINT or SIGTERM."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from .main import _init, _init_error, _stop_on_signals
from .plant_node import PlantNode
from .spinning import GONE
from ..engine import ModelError
from ..engine.threads import use_single_blas_thread

__all__ = ['main', 'parameter_files']

#: Timeout of each spin while waiting for the horizon [s].
SPIN_PERIOD = 0.5


def parameter_files(argv):
    """Return the paths given with ``--params-file`` in ``argv``, in order."""
    return [argv[index + 1] for index in range(len(argv) - 1) if argv[index] == '--params-file']


def _spin(executor, node, stop):
    """Spin until the plant finishes, SIGINT or SIGTERM (``stop``), or the context ends."""
    try:
        while node.context.ok() and not node.finished and not stop.is_set():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except GONE:
        if node.context.ok():
            raise


def _refuse(reason):
    """Report a bad start in one line; return exit code 2."""
    sys.stderr.write(f'qeelgs_plant: error: {reason}\n')
    rclpy.try_shutdown()
    return 2


def main(args=None):
    """Run the plant; return the exit code (0, or 2 for bad parameters)."""
    # The same kernels as a plant stepped offline: the states agree bit for bit.
    use_single_blas_thread()
    stop = _stop_on_signals()  # rclpy is started without its own handlers
    try:
        _init(args)
    except ModelError as error:  # a parameter file the reader refuses
        return _refuse(error)
    except GONE as error:  # rcl reports unreadable parameter files here
        return _refuse(_init_error(error))
    try:
        node = PlantNode(parameter_files(list(sys.argv if args is None else args)))
    except ModelError as error:
        return _refuse(error)
    if stop.is_set():
        rclpy.try_shutdown()
        return 0
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        _spin(executor, node, stop)
        if node.finished and node.context.ok():
            node.wait_for_delivery()
    finally:
        # After SIGINT or SIGTERM the context is gone: a logger without /rosout still prints.
        logger = node.get_logger() if node.context.ok() else rclpy.logging.get_logger(
            f'{node.get_name()}.shutdown')
        logger.info(f'plant stopped: {node.summary()}')
        executor.shutdown()
        node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
