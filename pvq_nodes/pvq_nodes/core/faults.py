"""Communication faults of the emulated SCADA links, without ROS: what to impair, and the per-message decision.

A link (``inverter/bus<N>``, ``meter/bus<N>``, ``substation``) has an ``uplink`` (telemetry) and a ``downlink``
(commands, setpoints); its receiver applies the impairment to what DDS delivered. :func:`decide` is pure:
outages and windows are judged on the receiver's sim time ``now_s``, random loss and jitter are drawn by
:func:`unit_draw` from ``(seed, link, direction, the message's sequence number)``, never from a time stamp. The
design is in docs/architecture.md, "Communication faults".
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

__all__ = [
    "DIRECTIONS",
    "STATE_DEGRADED",
    "STATE_DOWN",
    "STATE_UP",
    "Decision",
    "FaultSpecError",
    "LinkFaultTable",
    "LinkImpairment",
    "Outage",
    "decide",
    "is_link_name",
    "unit_draw",
]

#: The two directions of a link.
DIRECTIONS = ("uplink", "downlink")

#: Link states, the values of ``pvq_msgs/LinkState`` (the core imports no message code).
STATE_UP = 0          # no impairment in force
STATE_DOWN = 1        # inside an outage window: every message dropped
STATE_DEGRADED = 2    # random loss and/or added latency or jitter in force

_LINK_RE = re.compile(r"(?:inverter|meter)/bus[1-9][0-9]*|substation")
_IMPAIRMENT_KEYS = ("link", "direction", "outages", "loss_pct", "latency_s", "jitter_s", "from_s", "to_s")


class FaultSpecError(ValueError):
    """A fault description that cannot be used; the message names the field and the value."""


def is_link_name(name: object) -> bool:
    """True for ``inverter/bus<N>``, ``meter/bus<N>`` (N >= 1, no padding) and ``substation``."""
    return isinstance(name, str) and _LINK_RE.fullmatch(name) is not None


@dataclass(frozen=True)
class Outage:
    """The link carries nothing in ``[from_s, to_s)`` of sim time."""

    from_s: float
    to_s: float

    def covers(self, now_s: float) -> bool:
        return self.from_s <= now_s < self.to_s


@dataclass(frozen=True)
class LinkImpairment:
    """What one direction of one link suffers.

    :ivar link: ``inverter/bus<N>``, ``meter/bus<N>`` or ``substation``.
    :ivar direction: ``uplink`` or ``downlink``.
    :ivar outages: windows in which every message is dropped.
    :ivar loss_pct: share of messages dropped at random (0-100) while ``from_s <= t < to_s``.
    :ivar latency_s: delay added to every delivered message in that window.
    :ivar jitter_s: a further delay, uniform in ``[0, jitter_s]``, in that window.
    :ivar from_s: start of the window of loss, latency and jitter (sim time).
    :ivar to_s: its end (``None`` = to the end of the run).
    """

    link: str
    direction: str
    outages: tuple[Outage, ...] = ()
    loss_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    from_s: float = 0.0
    to_s: float | None = None

    def in_window(self, now_s: float) -> bool:
        """Whether loss, latency and jitter are in force at ``now_s``."""
        return self.from_s <= now_s and (self.to_s is None or now_s < self.to_s)

    def in_outage(self, now_s: float) -> bool:
        return any(outage.covers(now_s) for outage in self.outages)

    @property
    def degrades(self) -> bool:
        """Whether the window does anything at all (some loss, latency or jitter)."""
        return self.loss_pct > 0.0 or self.latency_s > 0.0 or self.jitter_s > 0.0

    def state_at(self, now_s: float) -> int:
        """:data:`STATE_DOWN` in an outage, else :data:`STATE_DEGRADED` in a window that does something, else
        :data:`STATE_UP`."""
        if self.in_outage(now_s):
            return STATE_DOWN
        if self.degrades and self.in_window(now_s):
            return STATE_DEGRADED
        return STATE_UP

    def in_force_at(self, now_s: float) -> tuple[float, float, float]:
        """``(loss_pct, latency_s, jitter_s)`` in force at ``now_s`` (zeros outside the window)."""
        if self.in_window(now_s):
            return self.loss_pct, self.latency_s, self.jitter_s
        return 0.0, 0.0, 0.0

    def boundaries_s(self) -> tuple[float, ...]:
        """Sorted sim times at which :meth:`state_at` or :meth:`in_force_at` may change."""
        times = {self.from_s}
        if self.to_s is not None:
            times.add(self.to_s)
        for outage in self.outages:
            times.update((outage.from_s, outage.to_s))
        return tuple(sorted(times))

    def to_dict(self) -> dict[str, Any]:
        return {
            "link": self.link, "direction": self.direction,
            "outages": [[outage.from_s, outage.to_s] for outage in self.outages],
            "loss_pct": self.loss_pct, "latency_s": self.latency_s, "jitter_s": self.jitter_s,
            "from_s": self.from_s, "to_s": self.to_s,
        }

    @classmethod
    def from_dict(cls, data: Any, where: str = "links[0]") -> "LinkImpairment":
        """Validate and build one impairment; errors name ``where.<field>`` and the value.

        ``outages`` items are ``[from_s, to_s]`` pairs or ``{"from_s": .., "to_s": ..}`` mappings.
        """
        if not isinstance(data, Mapping):
            raise FaultSpecError(f"{where}: must be a mapping, got {data!r}")
        unknown = [key for key in data if key not in _IMPAIRMENT_KEYS]
        if unknown:
            raise FaultSpecError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(_IMPAIRMENT_KEYS)})")
        if "link" not in data:
            raise FaultSpecError(f"{where}.link: missing")
        link = data["link"]
        if not is_link_name(link):
            raise FaultSpecError(f"{where}.link: must be inverter/bus<N>, meter/bus<N> or substation, got {link!r}")
        if "direction" not in data:
            raise FaultSpecError(f"{where}.direction: missing")
        direction = data["direction"]
        if direction not in DIRECTIONS:
            raise FaultSpecError(f"{where}.direction: must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
        loss_pct = _number(data.get("loss_pct", 0.0), f"{where}.loss_pct", min_value=0.0, max_value=100.0)
        latency_s = _number(data.get("latency_s", 0.0), f"{where}.latency_s", min_value=0.0)
        jitter_s = _number(data.get("jitter_s", 0.0), f"{where}.jitter_s", min_value=0.0)
        from_s = _number(data.get("from_s", 0.0), f"{where}.from_s", min_value=0.0)
        raw_to = data.get("to_s")
        to_s = None if raw_to is None else _number(raw_to, f"{where}.to_s", min_value=0.0)
        if to_s is not None and to_s < from_s:
            raise FaultSpecError(f"{where}.to_s: must be >= from_s ({from_s:g}), got {to_s!r}")
        raw_outages = data.get("outages", [])
        if raw_outages is None:
            raw_outages = []
        if not isinstance(raw_outages, (list, tuple)):
            raise FaultSpecError(f"{where}.outages: must be a list of [from_s, to_s], got {raw_outages!r}")
        outages = tuple(_outage(item, f"{where}.outages[{k}]") for k, item in enumerate(raw_outages))
        return cls(link=link, direction=direction, outages=outages, loss_pct=loss_pct, latency_s=latency_s,
                   jitter_s=jitter_s, from_s=from_s, to_s=to_s)


@dataclass(frozen=True)
class LinkFaultTable:
    """Every impairment of a run (or the part of it one receiving node applies), and the seed.

    The JSON form (the ``link_faults`` node parameter) is
    ``{"seed": 1, "links": [{"link": "inverter/bus5", "direction": "downlink", "outages": [[0.6, 1.2]],
    "loss_pct": 0.0, "latency_s": 0.0, "jitter_s": 0.0, "from_s": 0.0, "to_s": null}, ...]}``.
    At most one entry per ``(link, direction)``.
    """

    seed: int = 0
    links: tuple[LinkImpairment, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "links": [impairment.to_dict() for impairment in self.links]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LinkFaultTable":
        """Validate and build a table; a :class:`FaultSpecError` names the field path and the value."""
        if not isinstance(data, Mapping):
            raise FaultSpecError(f"link faults: must be a mapping with 'seed' and 'links', got {data!r}")
        unknown = [key for key in data if key not in ("seed", "links")]
        if unknown:
            raise FaultSpecError(f"{unknown[0]}: unknown key (known: seed, links)")
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise FaultSpecError(f"seed: must be an integer, got {seed!r}")
        raw_links = data.get("links", [])
        if raw_links is None:
            raw_links = []
        if not isinstance(raw_links, (list, tuple)):
            raise FaultSpecError(f"links: must be a list, got {raw_links!r}")
        links = []
        seen: dict[tuple[str, str], int] = {}
        for k, item in enumerate(raw_links):
            impairment = LinkImpairment.from_dict(item, f"links[{k}]")
            key = (impairment.link, impairment.direction)
            if key in seen:
                raise FaultSpecError(f"links[{k}]: {impairment.link} {impairment.direction} already given in "
                                     f"links[{seen[key]}] (one entry per link and direction)")
            seen[key] = k
            links.append(impairment)
        return cls(seed=seed, links=tuple(links))

    def to_json(self) -> str:
        """The ``link_faults`` parameter text."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "LinkFaultTable | None":
        """Parse a ``link_faults`` parameter: ``""`` (or only blanks) = no faults (``None``).

        :raises FaultSpecError: not JSON, or not a valid table.
        """
        if not text.strip():
            return None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise FaultSpecError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
        return cls.from_dict(data)

    def for_links(self, names: Iterable[str] | str, directions: Iterable[str] | str = DIRECTIONS
                  ) -> "LinkFaultTable":
        """The part of the table on links ``names`` in ``directions`` (what one receiving node applies)."""
        wanted_links = {names} if isinstance(names, str) else set(names)
        wanted_dirs = {directions} if isinstance(directions, str) else set(directions)
        return LinkFaultTable(seed=self.seed, links=tuple(
            imp for imp in self.links if imp.link in wanted_links and imp.direction in wanted_dirs))

    def impairment(self, link: str, direction: str) -> LinkImpairment | None:
        for imp in self.links:
            if imp.link == link and imp.direction == direction:
                return imp
        return None


@dataclass(frozen=True)
class Decision:
    """What the fault layer does with one received message.

    :ivar drop: the message is discarded.
    :ivar delay_s: sim time to hold a delivered message (0 when dropped).
    :ivar cause: ``"outage"`` or ``"loss"`` for a drop, ``"latency"`` for a delayed delivery, else ``None``.
    """

    drop: bool
    delay_s: float = 0.0
    cause: str | None = None


DELIVER = Decision(drop=False)


def unit_draw(seed: int, link: str, direction: str, sequence: int, purpose: str) -> float:
    """A number uniform in ``[0, 1)``, a stable function of its arguments.

    The contract: the first 8 bytes of the blake2b digest of the UTF-8 text
    ``"<seed>|<link>|<direction>|<sequence>|<purpose>"`` (integers in decimal), read as a big-endian integer and
    divided by 2**64. So the value is the same in every process, run and host (not Python's salted ``hash()``),
    draws for different purposes (``"loss"``, ``"jitter"``) of one message are independent, and nothing about
    when the message was stamped, sent or received enters it.

    :param sequence: the message's sequence number (telemetry: the device's sample count; commands and setpoints:
        the dispatch id), an integer >= 0.
    :raises ValueError: ``sequence`` negative or not an integer.
    """
    if isinstance(sequence, bool) or not isinstance(sequence, numbers.Integral) or sequence < 0:
        raise ValueError(f"sequence: must be an integer >= 0, got {sequence!r}")
    key = f"{int(seed)}|{link}|{direction}|{int(sequence)}|{purpose}".encode()
    digest = hashlib.blake2b(key, digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0 ** 64


def decide(table_or_impairment: LinkFaultTable | LinkImpairment | None, seed: int, sequence: int, now_s: float,
           *, link: str | None = None, direction: str | None = None) -> Decision:
    """Decide the fate of one message with sequence number ``sequence``, received at sim time ``now_s``.

    With a table, ``link`` and ``direction`` pick the impairment (none = deliver at once). Outages drop
    everything; in the window, the message is lost when ``unit_draw(seed, link, direction, sequence, "loss")``
    falls under ``loss_pct``, otherwise it is held for ``latency_s`` plus ``jitter_s`` times the ``"jitter"``
    draw. Whether a message is in an outage or the window depends on ``now_s``; whether it is lost and how long
    it is held only on the seed, the link, the direction and the sequence number.
    """
    if isinstance(table_or_impairment, LinkFaultTable):
        if link is None or direction is None:
            raise TypeError("decide() with a LinkFaultTable needs link= and direction=")
        impairment = table_or_impairment.impairment(link, direction)
    else:
        impairment = table_or_impairment
    if impairment is None:
        return DELIVER
    if impairment.in_outage(now_s):
        return Decision(drop=True, cause="outage")
    if not impairment.in_window(now_s):
        return DELIVER
    if impairment.loss_pct > 0.0:
        draw = unit_draw(seed, impairment.link, impairment.direction, sequence, "loss")
        if draw * 100.0 < impairment.loss_pct:
            return Decision(drop=True, cause="loss")
    delay_s = impairment.latency_s
    if impairment.jitter_s > 0.0:
        delay_s += impairment.jitter_s * unit_draw(seed, impairment.link, impairment.direction, sequence, "jitter")
    if delay_s > 0.0:
        return Decision(drop=False, delay_s=delay_s, cause="latency")
    return DELIVER


# ----- validation helpers -----------------------------------------------------------------------------
def _number(value: Any, where: str, *, min_value: float | None = None, max_value: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FaultSpecError(f"{where}: must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise FaultSpecError(f"{where}: must be a finite number, got {value!r}")
    if min_value is not None and number < min_value:
        raise FaultSpecError(f"{where}: must be >= {min_value:g}, got {value!r}")
    if max_value is not None and number > max_value:
        raise FaultSpecError(f"{where}: must be <= {max_value:g}, got {value!r}")
    return number


def _outage(item: Any, where: str) -> Outage:
    if isinstance(item, Mapping):
        unknown = [key for key in item if key not in ("from_s", "to_s")]
        if unknown:
            raise FaultSpecError(f"{where}.{unknown[0]}: unknown key (known: from_s, to_s)")
        for key in ("from_s", "to_s"):
            if key not in item:
                raise FaultSpecError(f"{where}.{key}: missing")
        raw_from, raw_to = item["from_s"], item["to_s"]
    elif isinstance(item, (list, tuple)) and len(item) == 2:
        raw_from, raw_to = item
    else:
        raise FaultSpecError(f"{where}: must be [from_s, to_s] or {{from_s, to_s}}, got {item!r}")
    from_s = _number(raw_from, f"{where}.from_s", min_value=0.0)
    to_s = _number(raw_to, f"{where}.to_s", min_value=0.0)
    if not from_s < to_s:
        raise FaultSpecError(f"{where}.to_s: must be > from_s ({from_s:g}), got {raw_to!r}")
    return Outage(from_s=from_s, to_s=to_s)
