"""TLS for links that leave the machine: `dream router` on a tls/ endpoint with a self-made
certificate; clients that trust its authority get through, others do not. `dream credentials`
for secure runs started by hand. (Authentication and access control at work are shown by the
`rogue` fault scenario, in test_faults.py.)"""

from __future__ import annotations

import shlex
import shutil
import stat
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import DREAM, ROOT

from base.runtime import free_port, wait_listening
from dream.secure import SecureRouter
from protocol.access import LOGGER, WORLD, agent_user
from protocol.keys import Keys
from protocol.session import ZenohOptions, open_session

needs_openssl = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="needs the openssl command to make certificates"
)


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_authority(directory: Path, name: str) -> Path:
    """A certificate authority of our own: its key and self-signed certificate."""
    openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-days",
        "2",
        "-subj",
        f"/CN={name}",
        "-keyout",
        f"{name}.key",
        "-out",
        f"{name}.pem",
        cwd=directory,
    )
    return directory / f"{name}.pem"


def make_router_certificate(directory: Path, authority: str) -> tuple[Path, Path]:
    """The router's key, and its certificate for 127.0.0.1 signed by `authority`."""
    openssl(
        "req",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-subj",
        "/CN=localhost",
        "-keyout",
        "router.key",
        "-out",
        "router.csr",
        cwd=directory,
    )
    (directory / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    openssl(
        "x509",
        "-req",
        "-in",
        "router.csr",
        "-CA",
        f"{authority}.pem",
        "-CAkey",
        f"{authority}.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "san.cnf",
        "-out",
        "router.pem",
        cwd=directory,
    )
    return directory / "router.pem", directory / "router.key"


@pytest.fixture
def tls_router(tmp_path: Path):
    ca = make_authority(tmp_path, "dream-ca")
    cert, key = make_router_certificate(tmp_path, "dream-ca")
    port = free_port()
    router = subprocess.Popen(
        DREAM + ["router", "--listen", f"tls/127.0.0.1:{port}", "--tls-cert", str(cert), "--tls-key", str(key)],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
    )
    try:
        wait_listening(port, {"router": router})
        yield f"tls/127.0.0.1:{port}", ca
    finally:
        router.terminate()
        router.wait(10)


def client(endpoint: str, ca: Path | None) -> ZenohOptions:
    return ZenohOptions(
        mode="client",
        listen=[],
        connect=[endpoint],
        tls_root_ca=str(ca) if ca else None,
        extra=[("connect/timeout_ms", "3000")],
    )


@needs_openssl
def test_clients_that_trust_the_authority_talk_over_tls(tls_router) -> None:
    endpoint, ca = tls_router
    got = threading.Event()
    with open_session(client(endpoint, ca)) as sub_side, open_session(client(endpoint, ca)) as pub_side:
        sub = sub_side.declare_subscriber("tls-test/**", lambda s: got.set() if s.payload.to_bytes() == b"hi" else None)
        for _ in range(50):  # until the subscription has reached the publisher's side
            pub_side.put("tls-test/x", b"hi")
            if got.wait(0.1):
                break
        sub.undeclare()
    assert got.is_set()


@needs_openssl
def test_a_client_without_the_authority_or_with_another_is_refused(tls_router, tmp_path: Path) -> None:
    endpoint, _ = tls_router
    other = tmp_path / "other"
    other.mkdir()
    for ca in (None, make_authority(other, "someone-else")):
        with pytest.raises(zenoh.ZError):
            with open_session(client(endpoint, ca)):
                pass


def test_credentials_command_writes_private_files_that_its_commands_name(tmp_path: Path) -> None:
    out = subprocess.run(
        DREAM + ["credentials", str(tmp_path), "--run", "demo", "--robots", "2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    commands = [shlex.split(line) for line in out.splitlines() if not line.startswith("#")]
    assert [c[1] for c in commands] == ["router", "world", "logger", "agent", "agent"]
    named = {
        Path(c[i + 1])
        for c in commands
        for i, a in enumerate(c)
        if a in ("--password-file", "--users-file", "--access")
    }
    assert len(named) == 2 + 4  # the router's list and rules, a password for each of the 4 processes
    for path in named:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    users = dict(line.split(":", 1) for line in (tmp_path / "users.txt").read_text().split())
    assert users["agent-1"] == (tmp_path / "agent-1.password").read_text() != users["agent-0"]


def test_no_agent_hears_the_truth_in_a_secure_run() -> None:
    """The router keeps the world's truth from every agent (and gives it to the logger); an agent still
    hears its own scans, so a silent subscriber is the rule at work, not a broken link."""
    keys = Keys("acl-truth")

    def session_of(router: SecureRouter, user: str) -> zenoh.Session:
        options = ZenohOptions(
            mode="client", listen=[], connect=[router.endpoint], user=user, password_file=str(router.passwords[user])
        )
        return open_session(options)

    with SecureRouter(keys.run, robots=1) as router:
        with (
            session_of(router, WORLD) as world,
            session_of(router, agent_user(0)) as agent,
            session_of(router, LOGGER) as logger,
        ):
            heard: dict[str, list[str]] = {"agent": [], "logger": []}
            for name, session in (("agent", agent), ("logger", logger)):
                for key in (keys.truth, keys.scan(0)):
                    session.declare_subscriber(key, lambda s, name=name: heard[name].append(str(s.key_expr)))
            time.sleep(1.0)
            for _ in range(5):
                world.put(keys.truth, b"truth")
                world.put(keys.scan(0), b"scan")
                time.sleep(0.1)
            time.sleep(1.0)
    assert heard["logger"].count(keys.truth) == 5 and heard["logger"].count(keys.scan(0)) == 5
    assert heard["agent"].count(keys.scan(0)) == 5
    assert keys.truth not in heard["agent"]
