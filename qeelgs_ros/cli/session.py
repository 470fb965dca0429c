"""
A short-lived ROS session of one ``qeelgs query`` command: its own context, node and spin thread.

The context has no signal handlers (Ctrl-C raises KeyboardInterrupt in the
main thread as usual); an executor spins the node in a background thread
(``spin_once`` in a loop, stopped by a flag before the executor is shut
down) while the main thread waits on futures with timeouts.  rclpy is
imported here only, so the offline subcommands work without ROS.
"""

import os
import threading
import time

__all__ = ['QueryTimeout', 'RosSession']


class QueryTimeout(Exception):
    """Nothing came within the timeout; the message says what did not come."""


def _domain():
    return os.environ.get('ROS_DOMAIN_ID') or '0'


class RosSession:
    """
    One rclpy context, node and spinning thread (a context manager).

    Parameters
    ----------
    name : str
        Base of the node name (the process id is appended).

    """

    def __init__(self, name='qeelgs_query'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self._stop = threading.Event()
        self.node = self.executor = self._thread = None
        try:
            self.node = rclpy.create_node(f'{name}_{os.getpid()}', context=self.context,
                                          start_parameter_services=False, enable_rosout=False)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            self._wakeup = self.node.create_guard_condition(lambda: None)
            self._thread = threading.Thread(target=self._spin, daemon=True)
            self._thread.start()
        except BaseException:
            self.close()
            raise

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Stop the spin thread, shut the executor down, destroy the node and the context."""
        self._stop.set()
        if self._thread is not None:
            self._wakeup.trigger()
            self._thread.join(5.0)
        if self.executor is not None:
            self.executor.shutdown()
        if self.node is not None:
            self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    # -- waiting -----------------------------------------------------------------------

    @staticmethod
    def wait(future, timeout, what):
        """Wait for ``future`` (completed by the spin thread); QueryTimeout names ``what``."""
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not future.done() and not done.wait(timeout):
            raise QueryTimeout(f'{what} within {timeout:g} s')
        return future.result()

    def in_spin_thread(self, function, *args, **kwargs):
        """
        Run ``function`` in the spin thread and return the future it returns.

        rclpy's ActionClient stores a request's future only after sending it,
        without a lock; sent from the spin thread, the response cannot be
        handled before the future exists.
        """
        task = self.executor.create_task(function, *args, **kwargs)
        self._wakeup.trigger()
        return self.wait(task, 10.0, 'the request could not be sent')

    def wait_until(self, ready, timeout, what):
        """Poll ``ready()`` every 10 ms until it holds; QueryTimeout names ``what``."""
        deadline = time.monotonic() + timeout
        while not ready():
            if time.monotonic() >= deadline:
                raise QueryTimeout(f'{what} within {timeout:g} s (is the node running, '
                                   f'on ROS_DOMAIN_ID={_domain()}?)')
            time.sleep(0.01)
        return deadline - time.monotonic()

    # -- services ----------------------------------------------------------------------

    def call(self, srv_type, name, request, timeout):
        """Call the service ``name``: wait for it, then for its answer, within ``timeout``."""
        client = self.node.create_client(srv_type, name)
        left = self.wait_until(client.service_is_ready, timeout, f'service {name} not found')
        future = client.call_async(request)
        return self.wait(future, max(left, 0.1),
                         f'service {name} is there but did not answer (a large request '
                         'may need a longer --timeout)')
