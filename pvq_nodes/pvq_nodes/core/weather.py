"""Real weather for the plants: a day of a TMY3 file as plane-of-array irradiance and cell temperature profiles.

:func:`tmy_day` reads a TMY3 file (pvlib ships real ones in ``pvlib/data``, e.g. ``723170TYA.CSV``, Greensboro
NC) with pvlib's reader, takes one calendar day of it, and turns each hour into the array's plane: the sun's
position at the middle of the hour (TMY values are hour-integrated and stamped at the hour's end), the
isotropic-sky transposition of GHI / DNI / DHI onto a south-facing plane tilted at the site's latitude
(``tilt_deg``, ``azimuth_deg``), and the SAPM cell temperature of an open-rack glass/polymer module from the
air temperature and wind. The profiles are linear between the hours' middles, t = 0 at ``from_hour`` local
standard time. No ROS; pvlib does the solar geometry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .profiles import Profile

__all__ = ["WeatherDay", "WeatherError", "resolve_tmy", "shipped_tmy_files", "tmy_day"]

_DAY_RE = re.compile(r"(\d{1,2})-(\d{1,2})")
#: the highest plane-of-array irradiance the plant models take (W/m2)
MAX_POA_W_M2 = 1500.0
ALBEDO = 0.2


class WeatherError(ValueError):
    """A weather file or day that cannot be used; the message names the file and the value."""


@dataclass(frozen=True)
class WeatherDay:
    """One day of weather as plant inputs.

    :ivar irradiance_w_m2: plane-of-array irradiance; :ivar temperature_c: cell temperature.
    :ivar site: the file's station name, latitude and longitude (for messages and summaries).
    """

    irradiance_w_m2: Profile
    temperature_c: Profile
    site: str


def shipped_tmy_files() -> list[str]:
    """The TMY files pvlib ships (``pvlib/data``)."""
    folder = _pvlib_data()
    return sorted(p.name for p in folder.iterdir() if p.suffix.upper() == ".CSV" and "TY" in p.name.upper())


def _pvlib_data() -> Path:
    import pvlib

    return Path(pvlib.__file__).resolve().parent / "data"


def resolve_tmy(spec: str, folder: Path | None = None) -> Path:
    """A TMY file: a path (relative to ``folder``), or the name of one pvlib ships.

    :raises WeatherError: no such file, naming the shipped ones.
    """
    path = Path(spec).expanduser()
    for candidate in ([path] if path.is_absolute() else [(folder or Path.cwd()) / path, _pvlib_data() / path.name]):
        if candidate.is_file():
            return candidate
    raise WeatherError(f"TMY file {spec!r} not found (pvlib ships {', '.join(shipped_tmy_files())})")


def tmy_day(path: Path, day: str = "06-21", *, tilt_deg: float | None = None, azimuth_deg: float = 180.0,
            from_hour: float = 0.0) -> WeatherDay:
    """``day`` (``MM-DD``) of the TMY3 file at ``path`` as plant profiles (see the module docstring).

    :raises WeatherError: a file pvlib cannot read as TMY3, a day that is not in it, a bad tilt or hour.
    """
    import pandas as pd
    import pvlib

    match = _DAY_RE.fullmatch(str(day).strip())
    if match is None:
        raise WeatherError(f"day {day!r}: must be MM-DD, e.g. 06-21")
    month, dom = int(match.group(1)), int(match.group(2))
    if not 0.0 <= float(from_hour) < 24.0:
        raise WeatherError(f"from_hour {from_hour!r}: must be within [0, 24)")
    try:
        data, meta = pvlib.iotools.read_tmy3(str(path), coerce_year=1990, map_variables=True)
    except Exception as exc:  # noqa: BLE001 - pvlib raises many kinds for a file that is not TMY3
        raise WeatherError(f"{path}: not a TMY3 file pvlib can read ({type(exc).__name__}: {exc})") from None
    hour_end = data.index
    rows = data[(hour_end - pd.Timedelta(minutes=30)).month == month]
    rows = rows[((rows.index - pd.Timedelta(minutes=30)).day == dom)]
    if len(rows) != 24:
        raise WeatherError(f"{path}: day {day!r} has {len(rows)} hours in the file, not 24 (is it a date?)")
    lat, lon = float(meta["latitude"]), float(meta["longitude"])
    tilt = lat if tilt_deg is None else float(tilt_deg)
    if not 0.0 <= tilt <= 90.0:
        raise WeatherError(f"tilt_deg {tilt_deg!r}: must be within [0, 90]")
    middle = rows.index - pd.Timedelta(minutes=30)
    sun = pvlib.solarposition.get_solarposition(middle, lat, lon, altitude=float(meta.get("altitude", 0.0)))
    poa = pvlib.irradiance.get_total_irradiance(tilt, float(azimuth_deg), sun["apparent_zenith"].to_numpy(),
                                                sun["azimuth"].to_numpy(), rows["dni"].to_numpy(),
                                                rows["ghi"].to_numpy(), rows["dhi"].to_numpy(), albedo=ALBEDO,
                                                model="isotropic")["poa_global"]
    poa = [min(MAX_POA_W_M2, max(0.0, float(x))) for x in poa]
    params = pvlib.temperature.TEMPERATURE_MODEL_PARAMETERS["sapm"]["open_rack_glass_polymer"]
    cell = pvlib.temperature.sapm_cell(pd.Series(poa, index=middle), rows["temp_air"].set_axis(middle),
                                       rows["wind_speed"].set_axis(middle), **params)
    t_s = tuple((m.hour + m.minute / 60.0 - float(from_hour)) * 3600.0 for m in middle)
    name = str(meta.get("Name", "")).strip('"')
    return WeatherDay(irradiance_w_m2=Profile(t_s, tuple(poa)),
                      temperature_c=Profile(t_s, tuple(float(c) for c in cell)),
                      site=f"{name} ({lat:.2f}, {lon:.2f}), {month:02d}-{dom:02d}")
