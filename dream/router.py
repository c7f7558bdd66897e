"""`dream router`: a Zenoh router for fleets that span several hosts.

No `zenohd` package exists on the registries; a Python session opened in router mode is a router.
"""

from __future__ import annotations

import argparse
import logging

from base.runtime import stop_on_signals
from protocol.session import DEFAULT_ENDPOINT, add_arguments, open_session, options_from_args

log = logging.getLogger(__name__)


def build_parser(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser)
    parser.set_defaults(mode="router")


def main(args: argparse.Namespace) -> int:
    stop = stop_on_signals()
    options = options_from_args(args)
    if not args.listen:
        options.listen = [DEFAULT_ENDPOINT]
    with open_session(options) as session:
        log.info("router %s listening on %s", session.zid(), ", ".join(options.listen))
        stop.wait()
    return 0
