"""``pvq case``: bring other tools' networks in as pvq case files.

    pvq case import NET.json --out CASE.m [--force]

NET.json is a pandapower net saved with ``pandapower.to_json``; pandapower reads and converts it
(:mod:`pvq_nodes.core.casefile.from_pandapower`), and CASE.m is a MATPOWER file that ``pvq run``, ``pvq pf`` and
``pvq scenario generate`` take as any other case. What the conversion changed or left out is printed.
"""

from __future__ import annotations

import argparse

from pvq_nodes.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    case = subparsers.add_parser("case", help="import networks from other tools as case files",
                                 description="Import networks from other tools as pvq case files.")
    verbs = case.add_subparsers(dest="verb", metavar="VERB", parser_class=type(case))
    verbs.required = True
    imp = verbs.add_parser("import", help="a pandapower net (to_json file) as a MATPOWER case file",
                           description="Convert a pandapower net saved with pandapower.to_json into a MATPOWER "
                                       "case file; pandapower is the reader, pvq's solvers run the grid.")
    imp.add_argument("net", metavar="NET.json", help="pandapower net written by pandapower.to_json")
    imp.add_argument("--out", required=True, metavar="CASE.m", help="MATPOWER case file to write")
    imp.add_argument("--force", action="store_true", help="overwrite CASE.m if it exists")
    imp.set_defaults(func=run_import)


def run_import(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pvq_nodes.core.casefile import CaseFileError, write_matpower
    from pvq_nodes.core.casefile.from_pandapower import import_pandapower

    out = Path(args.out)
    if out.suffix != ".m":
        raise CliError(f"--out: the case file must end in .m (MATPOWER), got {out.name!r}")
    if out.exists() and not args.force:
        raise CliError(f"{out} exists; pass --force to overwrite it")
    try:
        case = import_pandapower(Path(args.net), name=out.stem)
        write_matpower(case.network, out)
    except CaseFileError as exc:
        raise CliError(str(exc)) from None
    net = case.network
    print(f"wrote {out}: {net.n_bus} buses, {len(net.branches)} branches, {len(net.inverters)} PV inverters "
          f"({sum(g.s_rating_mva for g in net.inverters):.3f} MVA), {len(case.loads)} load buses, "
          f"{len(case.fixed)} buses with fixed injections")
    for note in case.notes:
        print(f"note: {note}")
    return 0
