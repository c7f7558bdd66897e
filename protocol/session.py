"""Opening a Zenoh session from command-line options: the one place that builds a Zenoh config.

Defaults suit one machine: peer mode, multicast scouting off, listening on loopback only. Peers that
connect to one endpoint find each other through gossip and form a mesh, so no router is needed.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")


@dataclass
class ZenohOptions:
    mode: str = "peer"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = field(default_factory=list)
    multicast: bool = False
    config_file: str | None = None
    #: Extra json5 settings as (path, json value) pairs, e.g. for auth or access control.
    extra: list[tuple[str, str]] = field(default_factory=list)

    def cli_args(self) -> list[str]:
        """The command-line flags that reproduce these options in another process."""
        args = ["--mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        for e in self.connect:
            args += ["--connect", e]
        if self.multicast:
            args.append("--multicast")
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        return args

    def config(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        # The publisher's clock on every sample: the logger records it as the publish time.
        conf.insert_json5("timestamping/enabled", json.dumps({"router": True, "peer": True, "client": True}))
        for path, value in self.extra:
            conf.insert_json5(path, value)
        return conf


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default="peer", help="Zenoh session mode (default: peer)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default tcp/127.0.0.1:0)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to, e.g. {DEFAULT_ENDPOINT} (repeatable)")
    g.add_argument("--multicast", action="store_true", help="turn multicast scouting on (off by default)")
    g.add_argument("--zenoh-config", metavar="PATH", help="a Zenoh json5 config file to start from")


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    return ZenohOptions(mode=args.mode,
                        listen=args.listen if args.listen else ["tcp/127.0.0.1:0"],
                        connect=args.connect or [], multicast=args.multicast,
                        config_file=args.zenoh_config)


def open_session(options: ZenohOptions) -> zenoh.Session:
    """Open a session; use it in a `with` block so that it is closed."""
    return zenoh.open(options.config())
