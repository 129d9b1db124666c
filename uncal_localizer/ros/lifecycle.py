"""
Managed (lifecycle) nodes: transitions that say why they failed, and autostart.

rclpy.lifecycle turns an exception in a transition callback into a silent ERROR; here
configure / activate / deactivate / cleanup run the node's own methods and a failure
(a bad map, a missing message package) is logged with its message and leaves the node
in its previous state, alive, so a lifecycle manager or `ros2 lifecycle set` can retry.
With ``autostart`` (default) the node configures and activates itself, so `ros2 run`
works without a manager.
"""

import traceback

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.timer import Timer

from .parameters import declare
from ..nav.parameters import LIFECYCLE_PARAMETERS

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class ManagedNode(LifecycleNode):
    """A LifecycleNode whose subclasses implement configure/activate/deactivate/cleanup."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.lifecycle_params = declare(self, LIFECYCLE_PARAMETERS)
        self.configured = False
        self.active = False

    # Subclasses override these; raise ValueError with a message to refuse a transition.
    def configure(self) -> None:
        """Read and validate parameters, load what the node needs, create publishers."""

    def activate(self) -> None:
        """Start subscriptions and timers."""

    def deactivate(self) -> None:
        """Stop subscriptions and timers (publishers stay, inactive)."""

    def cleanup(self) -> None:
        """Release what configure created."""

    def destroy_handles(self, handles: list) -> None:
        """Destroy the subscriptions and timers that activate created."""
        for handle in handles:
            if isinstance(handle, Timer):
                self.destroy_timer(handle)
            else:
                self.destroy_subscription(handle)

    def release_threads(self) -> None:
        """Stop the threads the node runs (called before the node is destroyed)."""

    def destroy_node(self) -> None:
        """Stop the node's threads first: a thread inside rcl at exit aborts the process."""
        self.release_threads()
        super().destroy_node()

    def autostart(self) -> None:
        """Configure and activate when the autostart parameter is true."""
        if not self.lifecycle_params['autostart']:
            self.get_logger().info('autostart is false: unconfigured, waiting for '
                                   'configure (ros2 lifecycle set or a lifecycle manager)')
            return
        if self.trigger_configure() == SUCCESS:
            self.trigger_activate()

    def _run(self, what: str, action) -> TransitionCallbackReturn:
        try:
            action()
        except ValueError as error:
            self.get_logger().error(f'{what} failed: {error}')
            return FAILURE
        except Exception as error:  # a bug: say where, keep the node alive
            self.get_logger().error(f'{what} failed: {type(error).__name__}: {error}\n'
                                    f'{traceback.format_exc()}')
            return FAILURE
        return SUCCESS

    def _cleanup_quietly(self) -> None:
        try:
            self.cleanup()
        except Exception as error:  # noqa: B902 - nothing may stop a failed configure
            self.get_logger().error(f'cleanup after a failure: {error}')
        self.configured = False

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Run configure(); on failure release what it created and stay unconfigured."""
        result = self._run('configure', self.configure)
        if result == SUCCESS:
            self.configured = True
            self.get_logger().info('configured')
        else:
            self._cleanup_quietly()
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Activate the lifecycle publishers, then run activate()."""
        super().on_activate(state)
        result = self._run('activate', self.activate)
        if result == SUCCESS:
            self.active = True
            self.get_logger().info('active')
        else:
            super().on_deactivate(state)
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Run deactivate(), then deactivate the lifecycle publishers."""
        result = self._run('deactivate', self.deactivate)
        super().on_deactivate(state)
        self.active = False
        self.get_logger().info('inactive')
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Run cleanup(): back to unconfigured."""
        result = self._run('cleanup', self.cleanup)
        self.configured = False
        return result

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop and release everything from whichever state the node is in."""
        if self.active:
            self._run('deactivate', self.deactivate)
            self.active = False
        if self.configured:
            self._cleanup_quietly()
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything; the node returns to unconfigured."""
        return self.on_shutdown(state)
