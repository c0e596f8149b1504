"""Ctrl-C that reaches the wheels: the halt goes out while the ROS context is still alive.

Since Humble, rclpy installs its own SIGINT handler, which shuts the context down *before*
``KeyboardInterrupt`` reaches user code; a publisher of a shut-down context cannot publish, and
``Context.on_shutdown`` callbacks run only after the shutdown, too late to send ``Motor(0, 0)``.
So the node initialises rclpy without its signal handlers
(``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``) and installs
:class:`ShutdownHalt`'s instead:

1. the first SIGINT / SIGTERM calls ``halt`` (the agent's interrupt: cancel, ``Motor(0, 0)``, the
   recording finished and marked ``interrupted``) while the context is alive, and asks the node
   to keep spinning until the stop guard lets go (the lab's MPC server keeps publishing until the
   goal's last timestamp, ``rollout.py``);
2. a second signal gives up waiting: one more ``halt``, then ``KeyboardInterrupt``;
3. :meth:`ShutdownHalt.on_context_shutdown`, registered with ``Context.on_shutdown``, covers a
   shutdown that came another way: it still tries the halt (the publisher may be gone) and
   finishes the recording, which needs no context.

Nothing here imports rclpy; tests drive it with a fake context.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

__all__ = ["ShutdownHalt"]


class ShutdownHalt:
    """Signal handlers that halt the robot before the context goes.

    Args:
        halt: ``halt(reason)`` stops the robot and finishes the recording (idempotent).
        log: ``log(text)`` for what could not be done.
    """

    def __init__(self, halt: Callable[[str], None], log: Callable[[str], None] = print):
        self.halt, self.log = halt, log
        self.signals = 0
        self.requested = False
        self._previous: dict[int, object] = {}

    def install(self, signals=(signal.SIGINT, signal.SIGTERM)) -> None:
        for sig in signals:
            self._previous[sig] = signal.signal(sig, self.on_signal)

    def uninstall(self) -> None:
        for sig, prev in self._previous.items():
            signal.signal(sig, prev)
        self._previous.clear()

    def _halt(self, reason: str) -> None:
        try:
            self.halt(reason)
        except Exception as e:  # the halt must not turn into a traceback that hides the stop
            self.log(f"halt failed: {type(e).__name__}: {e}")

    def on_signal(self, signum, frame=None) -> None:
        self.signals += 1
        name = signal.Signals(signum).name if isinstance(signum, int) else str(signum)
        self._halt(f"{name} (Ctrl-C or shutdown)")
        self.requested = True
        if self.signals > 1:
            raise KeyboardInterrupt

    def on_context_shutdown(self) -> None:
        self._halt("the ROS context was shut down")
