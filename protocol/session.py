"""Opening a Zenoh session from command-line options: the one place that builds a Zenoh config.

Defaults suit one machine: peer mode, multicast scouting off, listening on loopback only. Peers that
connect to one endpoint find each other through gossip and form a mesh, so no router is needed.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:  # at run time it loads where a session is opened: parsers import this module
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
    #: Credentials of this session (the password is read from a file, so that it never shows in `ps`).
    user: str | None = None
    password_file: str | None = None
    #: A router's list of `user:password` lines, and its access-control rules (json5), both files.
    users_file: str | None = None
    access_file: str | None = None
    #: TLS: the certificate authority that signed the router's certificate (to connect to a `tls/`
    #: endpoint), and the router's own certificate and key (to listen on one).
    tls_root_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    #: Extra json5 settings as (path, json value) pairs.
    extra: list[tuple[str, str]] = field(default_factory=list)

    #: The options that name a file, and their flags.
    FILE_FLAGS: ClassVar[dict[str, str]] = {
        "password_file": "--password-file",
        "users_file": "--users-file",
        "access_file": "--access",
        "tls_root_ca": "--tls-root-ca",
        "tls_cert": "--tls-cert",
        "tls_key": "--tls-key",
    }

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
        if self.user:
            args += ["--user", self.user]
        for name, flag in self.FILE_FLAGS.items():
            if getattr(self, name):
                args += [flag, getattr(self, name)]
        return args

    def config(self) -> zenoh.Config:
        import zenoh

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        # The publisher's clock on every sample: the logger records it as the publish time.
        conf.insert_json5("timestamping/enabled", json.dumps({"router": True, "peer": True, "client": True}))
        if self.user or self.password_file:
            if not (self.user and self.password_file):
                raise ValueError("--user and --password-file go together")
            password = Path(self.password_file).read_text().strip()
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": self.user, "password": password}))
        if self.users_file:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(self.users_file).resolve())))
        if self.access_file:
            conf.insert_json5("access_control", Path(self.access_file).read_text())
        if self.tls_root_ca:
            conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(self.tls_root_ca))
        if self.tls_cert or self.tls_key:
            if not (self.tls_cert and self.tls_key):
                raise ValueError("--tls-cert and --tls-key go together")
            conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(self.tls_cert))
            conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(self.tls_key))
        for path, value in self.extra:
            conf.insert_json5(path, value)
        return conf


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default="peer", help="Zenoh session mode (default: peer)")
    g.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default tcp/127.0.0.1:0)",
    )
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, e.g. {DEFAULT_ENDPOINT} (repeatable)",
    )
    g.add_argument("--multicast", action="store_true", help="turn multicast scouting on (off by default)")
    g.add_argument("--zenoh-config", metavar="PATH", help="a Zenoh json5 config file to start from")
    s = parser.add_argument_group("zenoh security (see docs/security.md)")
    s.add_argument("--user", help="user name to authenticate with (with --password-file)")
    s.add_argument("--password-file", metavar="PATH", help="file holding this user's password")
    s.add_argument("--users-file", metavar="PATH", help="router: file of user:password lines it accepts")
    s.add_argument("--access", dest="access_file", metavar="PATH", help="router: access-control rules (json5)")
    s.add_argument("--tls-root-ca", metavar="PATH", help="certificate authority to trust on tls/ endpoints")
    s.add_argument("--tls-cert", metavar="PATH", help="certificate to listen with on tls/ endpoints (with --tls-key)")
    s.add_argument("--tls-key", metavar="PATH", help="private key of --tls-cert")


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    return ZenohOptions(
        mode=args.mode,
        listen=args.listen if args.listen else ["tcp/127.0.0.1:0"],
        connect=args.connect or [],
        multicast=args.multicast,
        config_file=args.zenoh_config,
        user=args.user,
        **{name: getattr(args, name) for name in ZenohOptions.FILE_FLAGS},
    )


def open_session(options: ZenohOptions) -> zenoh.Session:
    """Open a session; use it in a `with` block so that it is closed."""
    import zenoh

    return zenoh.open(options.config())
