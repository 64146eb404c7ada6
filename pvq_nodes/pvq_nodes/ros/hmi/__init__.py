"""The web HMI: a live (or replayed) view of a run in the browser.

:class:`HmiView` turns the run's messages into what the page shows, :class:`HmiServer` serves the page and
pushes the view over a WebSocket (aiohttp), :class:`HmiBridge` feeds the view from the DDS domain, and
:func:`replay_bag` from a bag. The design is in docs/hmi.md.
"""

from .bridge import HmiBridge
from .replay import replay_bag
from .server import HmiServer
from .view import HmiView

__all__ = ["HmiBridge", "HmiServer", "HmiView", "replay_bag"]
