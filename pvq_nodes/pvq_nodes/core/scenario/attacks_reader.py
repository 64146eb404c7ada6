"""Reader of the ``attacks`` section: the attacker processes a run starts against itself (docs/security.md,
"Attacks").

Each entry is ``{kind, from_s, to_s, bus, breaker}``: ``kind`` one of
:data:`pvq_nodes.core.attacks.ATTACK_KINDS`, ``from_s`` within the run (default 0), ``to_s`` after it (default
``duration_s``), ``bus`` a metered load for the meter kinds and a plant for the inverter kinds, ``breaker`` one
of that meter's breakers for ``rogue_breaker``. A ``delay`` takes a meter the dispatcher monitors whose uplink
has no ``faults.links`` entry (the man in the middle is that link's fault layer).
"""

from __future__ import annotations

from typing import Any, Sequence

from ..attacks import ATTACK_KINDS, Attack
from ..faults import LinkFaultTable
from .errors import format_number
from .fields import FieldReader
from .model import UPLINK, LoadSpec, PlantSpec

__all__ = ["read_attacks"]

_ATTACK_KEYS = ("kind", "from_s", "to_s", "bus", "breaker")


def read_attacks(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], duration_s: float,
                 ctx: FieldReader, *, monitored: Sequence[int] = (),
                 link_faults: LinkFaultTable | None = None) -> tuple[Attack, ...]:
    if value is None:
        return ()
    entries = ctx.sequence(value, ("attacks",), "attack mappings {kind, from_s, to_s, bus, breaker}")
    attacks = []
    for i, entry in enumerate(entries):
        at = ("attacks", i)
        raw = ctx.mapping(entry, at, _ATTACK_KEYS, required=("kind",))
        kind = ctx.string(raw["kind"], at + ("kind",))
        if kind not in ATTACK_KINDS:
            raise ctx.error(at + ("kind",), f"unknown attack {kind!r}; attacks: {', '.join(ATTACK_KINDS)}")
        from_s = ctx.number(raw.get("from_s", 0.0), at + ("from_s",))
        to_s = ctx.number(raw.get("to_s", duration_s), at + ("to_s",))
        if not 0.0 <= from_s < duration_s:
            raise ctx.error(at + ("from_s",), f"must be within [0, duration_s = {format_number(duration_s)}), got "
                                              f"{format_number(from_s)}")
        if not to_s > from_s:
            raise ctx.error(at + ("to_s",), f"must be after from_s = {format_number(from_s)}, got "
                                            f"{format_number(to_s)}")
        needs = ATTACK_KINDS[kind][1]
        bus, breaker = 0, ""
        if needs:
            if "bus" not in raw:
                raise ctx.error(at, f"{kind} needs a bus (of a {'plant' if needs == 'inverter' else 'load meter'})")
            bus = ctx.integer(raw["bus"], at + ("bus",))
            choices = [p.bus for p in plants] if needs == "inverter" else [ld.bus for ld in loads]
            if bus not in choices:
                what = "plants" if needs == "inverter" else "load meters"
                raise ctx.error(at + ("bus",), f"bus {bus} is none of the {what} ({', '.join(map(str, choices))})")
        elif "bus" in raw:
            raise ctx.error(at + ("bus",), f"{kind} takes no bus")
        if needs == "breaker":
            names = [b.breaker for ld in loads if ld.bus == bus for b in ld.branches]
            breaker = ctx.string(raw.get("breaker", ""), at + ("breaker",))
            if breaker not in names:
                raise ctx.error(at + ("breaker",), f"{breaker!r} is not a breaker of meter bus {bus} "
                                                   f"({', '.join(names) or 'none'})")
        elif "breaker" in raw:
            raise ctx.error(at + ("breaker",), f"{kind} takes no breaker")
        attack = Attack(kind=kind, from_s=from_s, to_s=to_s, bus=bus, breaker=breaker)
        if kind == "delay":
            if bus not in monitored:
                shown = ", ".join(map(str, monitored)) or "none"
                raise ctx.error(at + ("bus",), f"delay: the dispatcher does not monitor meter bus {bus} "
                                               f"(dispatch.monitored_loads: {shown})")
            if link_faults is not None and link_faults.impairment(attack.target, UPLINK) is not None:
                raise ctx.error(at + ("bus",), f"delay: {attack.target}'s uplink has a faults.links entry already")
            if any(a.kind == "delay" and a.bus == bus for a in attacks):
                raise ctx.error(at + ("bus",), f"delay: a second delay of meter bus {bus}")
        attacks.append(attack)
    return tuple(attacks)
