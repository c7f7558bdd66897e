"""A small network of Linux network namespaces for one fault-scenario run: each robot its own host.

    root namespace (the base station)                    namespace dream-<tag>-r<k> (robot k)
    ---------------------------------                    -----------------------------------
    dream router  tcp/127.0.0.1:P, tcp/10.N.k.1:P  <-- veth dv<tag>h<k> == dv<tag>a<k> -->  dream agent --id k
    world, logger, `dream run` itself: clients of      10.N.k.1/24               10.N.k.2/24   --mode client
    the router over loopback                                                                  --connect tcp/10.N.k.1:P

Why this shape:

- The world and the logger stay in the root namespace, next to the router: they are the base
  station. A cut or a bad link is then always a *robot's* link, as on a real fleet, and the logger
  records everything that reaches the router (what a cut robot publishes while it is cut off is what
  the scenario destroys, and the checks say so).
- Every process is a Zenoh *client* of the one router: a star. In peer mode the peers would gossip
  their listening locators and try to link up directly (over addresses that mean other hosts in
  other namespaces); with clients, every byte of robot k goes over robot k's veth, so taking that
  link down cuts robot k off entirely, and a relay on it (netem) sees all of its traffic.
- The lease is lowered from Zenoh's 10 s to `LEASE_MS` (keep-alives every quarter of it), so that a
  cut link is noticed within about a second, and clients retry the router every `RETRY_MS` so that a
  healed robot is back within half a second; the same file is given to the router and to every
  child (`--zenoh-config`).
- For `netem` (the kernel here has no `tc netem`), each robot connects instead to its own relay
  (`dream.faults.relay`) listening on its host-side address, which holds back the bytes by
  100 +- 20 ms each way and "loses" a tenth of the chunks the way TCP loses a segment: it arrives
  one retransmission timeout late, in order.
- For `loss` (real packet loss), nftables rules drop a share of the packets on robot k's link, each
  way on arrival: an input-hooked chain in robot k's namespace drops what the base station sends,
  one in the root namespace (matching the veth's host side) what robot k sends. (An output hook
  would make the sender's `send` fail with EPERM: an error it sees, not a loss.) TCP retransmits
  what was dropped; `transport = "udp"` (a scenario's negative control) links the robots over UDP,
  where nothing does.

`Network` is a context manager: namespaces, veths and processes are removed even when the run fails.
"""

from __future__ import annotations

import json
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from base.runtime import free_port, wait_listening
from protocol.session import ZenohOptions

LEASE_MS = 1000
KEEP_ALIVE = 4  # keep-alive messages per lease
RETRY_MS = 200  # a client's first retry after losing the router ...
RETRY_MAX_MS = 500  # ... and its longest wait between retries


class NetworkUnavailable(RuntimeError):
    """Network namespaces cannot be made on this machine (no rights, no `ip`)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, stdin=subprocess.DEVNULL)


def _nft(ns: str | None, *args: str, script: str | None = None) -> str:
    """`nft ARGS` in namespace `ns` (None: the root namespace, the base station's); its output."""
    prefix = ["ip", "netns", "exec", ns] if ns else []
    return subprocess.run([*prefix, "nft", *args], input=script, capture_output=True, text=True, check=True).stdout


def unavailable(nftables: bool = False) -> str | None:
    """Why namespaces (with `nftables`: and nftables rules in them) cannot be made here, or None when
    they can (tries to make one)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on this machine"
    if nftables and shutil.which("nft") is None:
        return "no `nft` command (the nftables package) on this machine"
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    name = f"dream-probe-{secrets.token_hex(3)}"
    made = _ip("netns", "add", name, check=False)
    if made.returncode != 0:
        return f"`ip netns add` is not permitted here: {made.stderr.strip() or made.returncode}"
    try:
        if nftables:
            _nft(name, "add", "table", "inet", "probe")
    except subprocess.CalledProcessError as e:
        return f"nftables rules cannot be made in a namespace here: {e.stderr.strip() or e.returncode}"
    finally:
        _ip("netns", "del", name, check=False)
    return None


def zenoh_config(path: Path, lease_ms: int = LEASE_MS) -> Path:
    """The json5 file every process of the run starts from: a short lease, quick reconnection."""
    path.write_text(
        json.dumps(
            {
                "transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": KEEP_ALIVE}}},
                "connect": {
                    "retry": {"period_init_ms": RETRY_MS, "period_max_ms": RETRY_MAX_MS, "period_increase_factor": 1.5}
                },
            },
            indent=2,
        )
    )
    return path


def _free_subnet() -> int:
    """A second octet N such that no address of 10.N.0.0/16 is in use in the root namespace."""
    used = {int(m) for m in re.findall(r"inet 10\.(\d+)\.", _ip("-o", "-4", "addr").stdout)}
    start = 100 + secrets.randbelow(150)
    for i in range(150):
        n = 100 + (start - 100 + i) % 150
        if n not in used:
            return n
    raise NetworkUnavailable("no free 10.N.0.0/16 subnet for the namespaces")


@dataclass
class Link:
    """Robot k's host: its namespace and the veth pair that joins it to the root namespace."""

    robot: int
    ns: str
    host_if: str
    ns_if: str
    host_ip: str
    ns_ip: str
    endpoint: str = ""  # what robot k connects to: the router, or its relay
    cuts: list[dict] = field(default_factory=list)


class Network:
    """`with Network(robots) as net: net.configure(cfg); fly(cfg)`: one namespace per robot agent, a
    router in the root namespace, every process a client of it; `net.cut(k)`, `net.heal(k)`,
    `net.netem()`, `net.loss(percent)` act on the real links. `transport`: what the robots' links
    carry Zenoh over ("tcp", or "udp" for a negative control: datagrams, nothing retransmitted);
    `nftables`: the run needs nft rules (`loss`), so say so up front when they cannot be made."""

    def __init__(
        self,
        robots: int,
        relay: dict | None = None,
        lease_ms: int = LEASE_MS,
        seed: int = 0,
        transport: str = "tcp",
        nftables: bool = False,
    ) -> None:
        if transport not in ("tcp", "udp") or (relay is not None and transport != "tcp"):
            raise ValueError(f"robots' links over {transport!r}: tcp, or udp without a relay (a TCP relay)")
        self.robots = robots
        self.relay = relay  # {delay_ms, jitter_ms, loss, rto_ms} for netem, else None
        self.transport = transport
        self.nftables = nftables
        self.lease_ms = lease_ms
        self.seed = seed
        self.tag = secrets.token_hex(3)
        self.table = f"dream_{self.tag}"  # nftables table of this run, in the root and robots' namespaces
        self.links: list[Link] = []
        self.procs: dict[str, subprocess.Popen] = {}
        self.dir = Path(tempfile.mkdtemp(prefix=f"dream-net-{self.tag}-"))
        self.config = self.dir / "zenoh.json5"
        self.port = 0
        self.router_cmd: list[str] = []  # `dream router` on every address the fleet connects to
        self.relay_stats: dict[str, dict] = {}
        self.lossy: dict[int, dict] = {}  # robot -> its loss window under way
        self.losses: list[dict] = []  # every ended window: what the rules dropped, what TCP resent

    # ------------------------------------------------------------ set up
    def __enter__(self) -> Network:
        reason = unavailable(self.nftables)
        if reason:
            raise NetworkUnavailable(reason)
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _build(self) -> None:
        zenoh_config(self.config, self.lease_ms)
        n = _free_subnet()
        self.port = free_port()
        for k in range(self.robots):
            link = Link(
                k, f"dream-{self.tag}-r{k}", f"dv{self.tag}h{k}", f"dv{self.tag}a{k}", f"10.{n}.{k}.1", f"10.{n}.{k}.2"
            )
            self.links.append(link)
            _ip("netns", "add", link.ns)
            _ip("link", "add", link.host_if, "type", "veth", "peer", "name", link.ns_if)
            _ip("link", "set", link.ns_if, "netns", link.ns)
            _ip("addr", "add", f"{link.host_ip}/24", "dev", link.host_if)
            _ip("link", "set", link.host_if, "up")
            for cmd in (
                ["link", "set", "lo", "up"],
                ["addr", "add", f"{link.ns_ip}/24", "dev", link.ns_if],
                ["link", "set", link.ns_if, "up"],
                ["route", "add", "default", "via", link.host_ip],
            ):
                _ip("netns", "exec", link.ns, "ip", *cmd)
        listen = [f"tcp/127.0.0.1:{self.port}"]
        if self.relay is None:  # robots reach the router directly, on their own link's address
            listen += [f"{self.transport}/{link.host_ip}:{self.port}" for link in self.links]
            for link in self.links:
                link.endpoint = f"{self.transport}/{link.host_ip}:{self.port}"
        self.router_cmd = [
            sys.executable,
            "-m",
            "dream.cli",
            "router",
            *(a for e in listen for a in ("--listen", e)),
            "--zenoh-config",
            str(self.config),
        ]
        self.start_router()
        if self.relay is not None:
            for link in self.links:
                rport = free_port()
                link.endpoint = f"tcp/{link.host_ip}:{rport}"
                r = self.relay
                self._start(
                    f"relay/{link.robot}",
                    [
                        sys.executable,
                        "-m",
                        "dream.faults.relay",
                        "--listen",
                        f"{link.host_ip}:{rport}",
                        "--to",
                        f"127.0.0.1:{self.port}",
                        "--delay-ms",
                        str(r.get("delay_ms", 100)),
                        "--jitter-ms",
                        str(r.get("jitter_ms", 20)),
                        "--loss",
                        str(r.get("loss", 0.1)),
                        "--rto-ms",
                        str(r.get("rto_ms", 250)),
                        "--seed",
                        str(self.seed * 1000 + link.robot),
                        "--stats",
                        str(self.dir / f"relay-{link.robot}.json"),
                    ]
                    + (["--on"] if r.get("from_start") else []),
                )
        wait_listening(self.port, self.procs)

    def _start(self, name: str, cmd: list[str]) -> None:
        self.procs[name] = subprocess.Popen(cmd, start_new_session=True, stdin=subprocess.DEVNULL)

    def start_router(self) -> None:
        """Start the router on its endpoints: at the start, and again after `kill_router` (a fault
        scenario), when every client reconnects to the same addresses within `RETRY_MAX_MS`."""
        self._start("router", self.router_cmd)
        wait_listening(self.port, {"router": self.procs["router"]})

    def kill_router(self) -> None:
        """SIGKILL the router (the `kill_router` fault): every process loses its only link at once."""
        self.procs["router"].kill()
        self.procs["router"].wait()

    def configure(self, cfg) -> None:
        """Spread the fleet of `cfg` (a FleetConfig) over this network."""
        cfg.endpoint = f"tcp/127.0.0.1:{self.port}"
        cfg.zenoh_args = ["--mode", "client", "--zenoh-config", str(self.config)]
        for link in self.links:
            role = f"agent/{link.robot}"
            cfg.role_prefix[role] = ["ip", "netns", "exec", link.ns]
            cfg.role_connect[role] = link.endpoint
        cfg.own_session = ZenohOptions(mode="client", listen=[], connect=[cfg.endpoint], config_file=str(self.config))

    # ------------------------------------------------------------ faults
    def cut(self, robot: int) -> dict:
        """Take robot k's link down (its host-side veth): nothing passes either way."""
        link = self.links[robot]
        _ip("link", "set", link.host_if, "down")
        return {"link": link.host_if, "t_wall_ns": time.time_ns(), "t_mono": time.monotonic()}

    def heal(self, robot: int) -> dict:
        link = self.links[robot]
        _ip("link", "set", link.host_if, "up")
        return {"link": link.host_if, "t_wall_ns": time.time_ns(), "t_mono": time.monotonic()}

    def netem(self, on: bool = True) -> dict:
        """Every robot's relay starts (or stops) holding back and losing traffic."""
        relays = [name for name in self.procs if name.startswith("relay/")]
        if not relays:
            raise RuntimeError("netem needs the scenario's [network] relay settings")
        assert self.relay is not None  # relays are started only with relay settings (`__enter__`)
        for name in relays:
            self.procs[name].send_signal(signal.SIGUSR1 if on else signal.SIGUSR2)
        settings = {k: self.relay[k] for k in ("delay_ms", "jitter_ms", "loss") if k in self.relay} if on else {}
        return {"relays": relays, **settings, "t_wall_ns": time.time_ns(), "t_mono": time.monotonic()}

    def loss(self, percent: int, robot: int | None = None) -> dict:
        """Robot K's link (every robot's, by default) starts to drop `percent` % of its packets each
        way, as they arrive (the module's docstring says where, and why not as they leave)."""
        if type(percent) is not int or not 0 < percent <= 100:
            raise ValueError(f"loss of {percent!r} %: a whole number from 1 to 100 (nft's numgen mod 100)")
        links = self._targets(robot)
        if busy := [link.robot for link in links if link.robot in self.lossy]:
            raise RuntimeError(f"robots {busy} are losing packets already")
        for link in links:
            for ns, chain, arrives_on in self._ways(link).values():
                _nft(
                    ns,
                    "-f",
                    "-",
                    script=f"table inet {self.table} {{ chain {chain} {{ type filter hook input priority 0; "
                    f'policy accept; iifname "{arrives_on}" numgen random mod 100 < {percent} '
                    "counter drop; }; }",
                )
            self.lossy[link.robot] = {"robot": link.robot, "percent": percent, "resent": self._resent(link)}
        return {
            "robots": [link.robot for link in links],
            "nft_table": self.table,
            "t_wall_ns": time.time_ns(),
            "t_mono": time.monotonic(),
        }

    def loss_clear(self, robot: int | None = None) -> dict:
        """Robot K's link (every losing one, by default) stops dropping; what its rules dropped and
        what TCP resent meanwhile is kept (`report`)."""
        ended = [self._end_loss(link) for link in self._targets(robot) if link.robot in self.lossy]
        return {
            "robots": [w["robot"] for w in ended],
            "windows": ended,
            "t_wall_ns": time.time_ns(),
            "t_mono": time.monotonic(),
        }

    def _targets(self, robot: int | None) -> list[Link]:
        return self.links if robot is None else [self.links[robot]]

    def _ways(self, link: Link) -> dict[str, tuple[str | None, str, str]]:
        """Where each way of robot k's link loses packets: (namespace, nft chain, interface they arrive on)."""
        return {"to_robot": (link.ns, "loss", link.ns_if), "from_robot": (None, f"loss{link.robot}", link.host_if)}

    def _resent(self, link: Link) -> dict[str, dict[str, int]]:
        """Segments retransmitted so far on robot k's TCP connections, per way: to the robot by the
        base station's sockets on the link's host-side address, from it by the robot's own."""
        return {"to_robot": _tcp_resent(None, link.host_ip), "from_robot": _tcp_resent(link.ns)}

    def _end_loss(self, link: Link) -> dict:
        start = self.lossy.pop(link.robot)
        resent = self._resent(link)
        window = {"robot": link.robot, "percent": start["percent"], "dropped": {}, "retransmitted": {}}
        for way, (ns, chain, _) in self._ways(link).items():
            listing = json.loads(_nft(ns, "-j", "list", "chain", "inet", self.table, chain))["nftables"]
            window["dropped"][way] = sum(
                e["counter"]["packets"]
                for item in listing
                if "rule" in item
                for e in item["rule"]["expr"]
                if "counter" in e
            )
            _nft(ns, "delete", "chain", "inet", self.table, chain)
            # (a connection opened during the window counts whole; one closed during it is not seen)
            window["retransmitted"][way] = sum(
                max(0, n - start["resent"][way].get(conn, 0)) for conn, n in resent[way].items()
            )
        self.losses.append(window)
        return window

    # ------------------------------------------------------------ tear down
    def report(self) -> dict:
        return {
            "namespaces": [link.ns for link in self.links],
            "router_port": self.port,
            "endpoints": {f"agent/{link.robot}": link.endpoint for link in self.links},
            "lease_ms": self.lease_ms,
            "relay": self.relay,
            "relay_stats": self.relay_stats,
            "transport": self.transport,
            "loss": self.losses,
        }

    def close(self) -> None:
        """Read every loss window still open (while the router's sockets are there), then remove it all."""
        try:
            for robot in list(self.lossy):
                self._end_loss(self.links[robot])
        finally:
            self._teardown()

    def _teardown(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for name in self.procs:
            if name.startswith("relay/"):
                stats = self.dir / f"relay-{name.split('/')[1]}.json"
                if stats.exists():
                    self.relay_stats[name] = json.loads(stats.read_text())
        for link in self.links:
            _ip("netns", "del", link.ns, check=False)  # takes the namespace's end of the veth with it
            _ip("link", "del", link.host_if, check=False)  # (gone already, unless the move had failed)
        if self.losses or self.lossy:  # the robots' tables went with their namespaces; the root one:
            subprocess.run(
                ["nft", "delete", "table", "inet", self.table], capture_output=True, stdin=subprocess.DEVNULL
            )
        shutil.rmtree(self.dir, ignore_errors=True)
        self.procs.clear()


def _tcp_resent(ns: str | None, local: str | None = None) -> dict[str, int]:
    """Per TCP connection ("local peer") in namespace `ns` (None: the root one), only those on address
    `local` if given: the segments it has retransmitted since it opened (`ss -ti`: retrans:now/total)."""
    prefix = ["ip", "netns", "exec", ns] if ns else []
    out = subprocess.run(
        [*prefix, "ss", "-tinH", *(["src", local] if local else [])],
        capture_output=True,
        text=True,
        check=True,
        stdin=subprocess.DEVNULL,
    ).stdout
    resent: dict[str, int] = {}
    conn = None
    for line in out.splitlines():
        if not line[:1].isspace():  # a connection's line; its details follow, indented
            cols = line.split()
            conn = f"{cols[3]} {cols[4]}"
            resent[conn] = 0
        elif conn and (m := re.search(r"\bretrans:\d+/(\d+)", line)):
            resent[conn] = int(m.group(1))
    return resent


def leftovers() -> list[str]:
    """Namespaces of earlier runs that were not removed (a killed runner): for a manual clean-up."""
    return [
        line.split()[0] for line in _ip("netns", "list", check=False).stdout.splitlines() if line.startswith("dream-")
    ]


if __name__ == "__main__":  # python -m dream.faults.network: say whether namespaces can be made here
    why = unavailable()
    print(why or f"network namespaces can be made here; leftovers: {leftovers() or 'none'}")
    sys.exit(1 if why else 0)
