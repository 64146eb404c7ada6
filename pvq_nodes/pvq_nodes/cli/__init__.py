"""The ``pvq`` command line. Each sub-command lives in its own module with a ``register(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from pvq_nodes.process.leave import keep_participants_to_the_end, leave_process, participants_kept

# Sub-command modules, in the order ``pvq --help`` lists them. A module that fails to import (for
# example one that needs rclpy when ROS is not set up) only disables its own sub-commands.
COMMAND_MODULES = (
    "pvq_nodes.cli.grid_cmd",      # pf, opf
    "pvq_nodes.cli.plant_cmd",     # plant curve, plant step
    "pvq_nodes.cli.run_cmd",       # run
    "pvq_nodes.cli.scenario_cmd",  # scenario generate, scenario check
    "pvq_nodes.cli.case_cmd",      # case import
    "pvq_nodes.cli.keys_cmd",      # keys create, keys show, keys check
    "pvq_nodes.cli.breaker_cmd",   # breaker (signed breaker operations)
    "pvq_nodes.cli.topic_cmd",     # topic list, topic info, topic echo, topic pub, topic hz
    "pvq_nodes.cli.node_cmd",      # node list
    "pvq_nodes.cli.param_cmd",     # param list, param get
    "pvq_nodes.cli.service_cmd",   # service list, service call
    "pvq_nodes.cli.foxglove_cmd",  # foxglove (live WebSocket bridge)
    "pvq_nodes.cli.hmi_cmd",       # hmi (web HMI, live or from a bag)
    "pvq_nodes.cli.bag_cmd",       # bag info, bag echo, bag plot
    "pvq_nodes.cli.experiment_cmd",
    "pvq_nodes.cli.controller_cmd",  # controller new
)


#: Commands that join the ROS graph of the domain they are started in (``ROS_DOMAIN_ID``, checked first).
GRAPH_COMMANDS = ("topic", "node", "param", "service", "breaker", "foxglove", "hmi")


class CliError(Exception):
    """A user error: printed as one line ``pvq: error: ...`` with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like argparse but without the usage dump
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pvq", description="PV reactive-power SCADA emulation over ROS 2 / DDS.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # not written yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command in GRAPH_COMMANDS:      # rcl would raise a traceback or Fast DDS its raw error
            from pvq_nodes.process.contract import domain_id_env_problem

            problem = domain_id_env_problem(os.environ)
            if problem:
                raise CliError(problem)
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"pvq: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pvq: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `pvq topic echo ... | head`: the reader left, not an error of ours
        sys.stderr.close()
        return 0


def run() -> None:
    """The ``pvq`` command: :func:`main`, then the exit. A command that made a DDS participant (the topic and node
    tools) leaves without its teardown (:mod:`pvq_nodes.process.leave`)."""
    keep_participants_to_the_end()
    code = main()
    if participants_kept():
        leave_process(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
