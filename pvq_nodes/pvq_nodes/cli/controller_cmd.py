"""``pvq controller new NAME``: a skeleton plug-in controller, its test and a scenario that runs it.

    pvq controller new NAME [--dir FOLDER] [--base SCENARIO] [--force]

Writes ``FOLDER/NAME/`` (default: the current folder) with ``NAME.py`` (class ``CamelName``: every plant gives a
share of its Q headroom, the place to put an algorithm), ``test_NAME.py`` (pytest: the controller's commands on
the thesis feeder pass pvq's checks), ``NAME.yaml`` (the ``--base`` scenario, default ``variable_load``, with
``dispatch: {mode: plugin, controller: NAME:CamelName}``) and a README. ``pvq run FOLDER/NAME/NAME.yaml`` runs
it; ``python -m pytest FOLDER/NAME`` tests it. Exit codes: 0 written; 2 a bad name, base or existing folder.
"""

from __future__ import annotations

import argparse
import keyword
import re
from pathlib import Path

from pvq_nodes.cli import CliError

_NAME_RE = re.compile(r"[a-z][a-z0-9_]{0,39}")

_CONTROLLER = '''"""{name}: a pvq plug-in controller (docs/controllers.md, "The Python API").

pvq builds it once as ``{cls}(network, options)`` and calls ``dispatch(inputs, t_s)`` at every dispatch tick.
"""

from pvq_nodes.core.controller import ControllerCommands


class {cls}:
    """Every plant gives ``share`` of the reactive power it has left at its real power (replace with yours)."""

    def __init__(self, network, options):
        self.network = network                      # pvq_nodes.core.network.Network: buses, branches, inverters
        self.share = float(options.get("share", 0.5))
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"options.share must be within 0..1, got {{self.share}}")

    def dispatch(self, inputs, t_s):
        """``inputs``: pvq_nodes.core.controller.ControllerInputs (measured P, loads, voltages, availability,
        capability); returns the Q of every plant (generator convention: positive supplies vars)."""
        q_mvar = {{bus: self.share * inputs.q_max_mvar[bus] for bus in inputs.plant_buses}}
        return ControllerCommands(q_mvar=q_mvar, status="{name}")
'''

_TEST = '''"""Tests of {name} on the thesis feeder (run: python -m pytest {name}): its commands are used as they are."""

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pvq_nodes.core.casefile import read_case                # noqa: E402
from pvq_nodes.core.controller import load_controller        # noqa: E402
from pvq_nodes.core.dispatch import DispatchAlarm, Dispatcher  # noqa: E402
from {name} import {cls}                                     # noqa: E402

PLANTS, LOADS = (3, 5), (4, 6)


@pytest.fixture()
def network():
    return read_case("thesis").with_inverters({{3: 0.5, 5: 0.5}})


def dispatch_once(network, p_mw):
    """One dispatch at 1 s on fresh telemetry: the plants at ``p_mw``, the loads of thesis 5.3."""
    controller = load_controller("{name}:{cls}", network, {{"share": 0.5}},
                                 search_path=[str(Path(__file__).resolve().parent)])
    dispatcher = Dispatcher(network, PLANTS, LOADS, controller=controller, controller_name="{name}")
    for bus, p in zip(PLANTS, p_mw):
        assert dispatcher.book.record_inverter(bus, p, 0.99)
    for bus in LOADS:
        assert dispatcher.book.record_meter(bus, 3.0, 1.7, 0.99)
    return dispatcher.dispatch(1.0)


def test_every_plant_gets_a_command_pvq_uses_as_it_is(network):
    outcome = dispatch_once(network, (0.3, 0.4))
    # no alarm and no note: nothing was clipped to a capability or replaced
    assert outcome.alarm == DispatchAlarm.NONE and not outcome.alarm_text, outcome.alarm_text
    for bus, p in zip(PLANTS, (0.3, 0.4)):
        q = outcome.q_cmd_mvar[bus]
        assert math.isfinite(q) and abs(q) <= math.sqrt(0.5 ** 2 - p ** 2) + 1e-9


def test_a_bad_option_is_refused(network):
    with pytest.raises(ValueError):
        {cls}(network, {{"share": 2.0}})
'''

_README = '''# {name}

A pvq plug-in controller made by `pvq controller new {name}`.

```bash
pvq run {rel}/{name}.yaml                 # the {base} scenario, dispatched by {cls}
python -m pytest {rel}                     # its tests
```

`{name}.py` is the algorithm; docs/controllers.md lists the inputs it gets and the checks made on its commands.
'''


def register(subparsers: argparse._SubParsersAction) -> None:
    controller = subparsers.add_parser("controller", help="plug-in controllers: new",
                                       description="Start a plug-in controller of your own (docs/controllers.md).")
    verbs = controller.add_subparsers(dest="verb", metavar="VERB", parser_class=type(controller))
    verbs.required = True
    new = verbs.add_parser("new", help="a skeleton controller, its test and a scenario that runs it",
                           description="Write NAME/ with NAME.py, test_NAME.py, NAME.yaml and README.md.")
    new.add_argument("name", metavar="NAME", help="a Python module name: lower case letters, digits, '_'")
    new.add_argument("--dir", type=Path, default=Path("."), metavar="FOLDER", help="where NAME/ goes (default: .)")
    new.add_argument("--base", default="variable_load", metavar="SCENARIO",
                     help="the scenario the new one is made from (shipped name or file; default variable_load)")
    new.add_argument("--force", action="store_true", help="overwrite the files of an existing NAME/")
    new.set_defaults(func=run_new)


def class_name(name: str) -> str:
    """``my_volt_var`` -> ``MyVoltVar``."""
    return "".join(part[:1].upper() + part[1:] for part in name.split("_") if part) or "Controller"


def run_new(args: argparse.Namespace) -> int:
    import yaml

    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.core.scenario.files import locate_scenario

    name = args.name
    if not _NAME_RE.fullmatch(name) or keyword.iskeyword(name):
        raise CliError(f"NAME {name!r}: a Python module name (a lower-case letter, then lower-case letters, digits "
                       f"or '_', at most 40), not a keyword")
    cls = class_name(name)
    folder = args.dir / name
    files = {f"{name}.py": "", f"test_{name}.py": "", f"{name}.yaml": "", "README.md": ""}
    if folder.exists() and not args.force:
        raise CliError(f"{folder}: already exists; refusing to overwrite it (pass --force)")
    try:
        base_path, _display = locate_scenario(args.base)
        load_scenario(base_path, read_keystore=False)
        data = yaml.safe_load(base_path.read_text())
    except (ScenarioError, OSError, yaml.YAMLError) as exc:
        raise CliError(f"--base {args.base}: {exc}") from None
    dispatch = {k: v for k, v in (data.get("dispatch") or {}).items() if k not in ("enabled", "mode")}
    dispatch.update({"mode": "plugin", "controller": f"{name}:{cls}", "options": {"share": 0.5}})
    network = data.get("network")
    if isinstance(network, str) and not Path(network).is_absolute() and (base_path.parent / network).exists():
        data["network"] = str((base_path.parent / network).resolve())   # a case file beside the base scenario
    data.update({"name": name, "description": f"{data.get('name', args.base)} dispatched by the plug-in {cls} "
                                              f"(pvq controller new {name})", "dispatch": dispatch})
    files[f"{name}.py"] = _CONTROLLER.format(name=name, cls=cls)
    files[f"test_{name}.py"] = _TEST.format(name=name, cls=cls)
    files[f"{name}.yaml"] = (f"# made by `pvq controller new {name}` from {base_path.name}\n"
                             + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    files["README.md"] = _README.format(name=name, cls=cls, base=args.base, rel=folder.as_posix())
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for file, text in files.items():
            (folder / file).write_text(text)
    except OSError as exc:
        raise CliError(f"{folder}: cannot write the skeleton: {exc.strerror}") from None
    try:
        load_scenario(folder / f"{name}.yaml", read_keystore=False)     # the controller imports and builds
    except ScenarioError as exc:
        raise CliError(f"the new scenario does not load (a bug of pvq controller new): {exc}") from None
    print(f"wrote {folder}/: {', '.join(files)}")
    print(f"  run it:  pvq run {folder.as_posix()}/{name}.yaml")
    print(f"  test it: python -m pytest {folder.as_posix()}")
    return 0
