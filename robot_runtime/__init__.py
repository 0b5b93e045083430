"""robot-runtime: an asyncio runtime for a social robot in multi-party conversation.

The public plugin API is what this module exports; plugins (the built-in ones included) use nothing else from the
core except the standard topics in :mod:`robot_runtime.topics` and the hardware interfaces.
"""

from .bus import Bus, Message, Policy, Subscription, Topic, drop_oldest, latest, reliable
from .clock import Clock, FakeClock, RealClock, wait_for
from .config import ConfigError, setting
from .errors import UserError
from .hookspec import hookimpl
from .module import Context, Module, ModuleError, NoConfig

__version__ = "0.1.0"

__all__ = [
    "Bus", "Clock", "ConfigError", "Context", "FakeClock", "Message", "Module", "ModuleError", "NoConfig", "Policy",
    "RealClock", "Subscription", "Topic", "UserError", "drop_oldest", "hookimpl", "latest", "reliable", "setting",
    "wait_for",
]
