"""Security of the zenoh bus, with real zenoh sessions on 127.0.0.1.

1. Every kind of session the project opens (Bus, DeviceSession, the side publisher of ``rtp bench``, the
   publisher script of benchmarks/bench_links.py, the secured router and clients) listens on 127.0.0.1 only
   and opens no UDP socket (no multicast scouting): checked on the sockets the process owns (/proc).
2. The user/password + access-control config of ``rt_pipeline.io.security``: wrong credentials get nothing
   through, an authenticated puma gets only its own keys through, and the checks fail when the ACL is off
   (so they can see a leak).
3. Config warnings: listening on all interfaces or multicast scouting on, printed when a Bus opens.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from hw_emulators.devices.transport import DeviceSession
from rt_pipeline.errors import ConfigError
from rt_pipeline.io import security
from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone

ROOT = Path(__file__).resolve().parents[2]
ARRIVE_S = 5.0  # allowed messages arrive in well under 1 ms here; generous for a loaded machine
GRACE_S = 0.3  # after an allowed sentinel arrived, how long a denied message still gets to show up
PROBE = b"probe"  # what _barrier puts; _collect leaves it out


# -- sockets of a process, from /proc --------------------------------------------------------------------
def _address(field: str) -> tuple[str, int]:
    ip, port = field.split(":")
    if len(ip) == 8:
        host = socket.inet_ntop(socket.AF_INET, struct.pack("<I", int(ip, 16)))
    else:
        host = socket.inet_ntop(socket.AF_INET6, b"".join(struct.pack("<I", int(ip[i:i + 8], 16))
                                                          for i in range(0, 32, 8)))
    return host, int(port, 16)


def process_sockets(pid: int | str = "self") -> set[tuple[str, str, int, str, str]]:
    """(protocol, local host, local port, TCP state, inode) of every inet socket the process holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/{pid}/net/{proto}") as fh:
            next(fh)
            for line in fh:
                f = line.split()
                if f[9] in inodes:
                    host, port = _address(f[1])
                    found.add((proto, host, port, f[3], f[9]))
    return found


LISTEN = "0A"


def exposure(sockets: set) -> list[str]:
    """What in these sockets is not loopback-only: a TCP listener off 127.0.0.1, any UDP socket (scouting)."""
    bad = []
    for proto, host, port, state, _ in sockets:
        if proto.startswith("udp"):
            bad.append(f"{proto} socket on {host}:{port} (multicast scouting?)")
        elif state == LISTEN and host != "127.0.0.1":
            bad.append(f"{proto} listener on {host}:{port}")
        elif host != "127.0.0.1":
            bad.append(f"{proto} connection from {host}:{port}")
    return bad


def test_the_socket_check_sees_a_listener_off_127_0_0_1_and_a_udp_socket() -> None:
    before = process_sockets()
    with socket.socket() as tcp, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        tcp.bind(("127.0.0.2", 0))
        tcp.listen()
        udp.bind(("127.0.0.1", 0))
        bad = exposure(process_sockets() - before)
    assert len(bad) == 2 and any("listener on 127.0.0.2" in b for b in bad) and any("udp" in b for b in bad)


def _first(sub, timeout_s: float = ARRIVE_S):
    """The first sample of ``sub`` within the timeout, else None (never blocks for ever)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is not None:
            return sample
        time.sleep(0.001)
    return None


def _matched(publisher, timeout_s: float = ARRIVE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def _effective(config: zenoh.Config) -> dict:
    return {key: json.loads(config.get_json(key)) for key in ("mode", "listen/endpoints", "connect/endpoints",
                                                                 "scouting/multicast/enabled")}


def test_bus_and_device_sessions_listen_on_loopback_only_without_multicast() -> None:
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    for config in (BusConfig(listen=(hub,)), BusConfig(connect=(hub,))):
        eff = _effective(config.zenoh_config())
        assert eff["scouting/multicast/enabled"] is False and eff["mode"] == "peer"
        assert all(e.startswith("tcp/127.0.0.1:") for e in eff["listen/endpoints"] + eff["connect/endpoints"])
    before = process_sockets()
    with Bus(BusConfig(listen=(hub,))) as listener, Bus(BusConfig(connect=(hub,))) as connector:
        device = DeviceSession(connect=(hub,))
        try:
            sub = listener.subscribe_fifo("rtp/test/state")
            pub = device.publisher("rtp/test/state")
            assert _matched(pub)
            pub.put(b"x")
            assert _first(sub) is not None  # the device joined through the hub
            assert connector.session.info.peers_zid()
            new = process_sockets() - before
        finally:
            device.close()
    listeners = {(h, p) for proto, h, p, state, _ in new if state == LISTEN}
    assert ("127.0.0.1", int(hub.rsplit(":", 1)[1])) in listeners and len(listeners) == 3  # hub + 2 ephemeral
    assert exposure(new) == []


def test_the_bench_side_publisher_sessions_stay_on_loopback(monkeypatch: pytest.MonkeyPatch,
                                                             tmp_path: Path) -> None:
    from rt_pipeline.launch import bench

    real_open = zenoh.open
    opened: list[tuple[dict, set]] = []

    def recording_open(config: zenoh.Config, **kwargs):
        before = process_sockets()
        session = real_open(config, **kwargs)
        opened.append((_effective(config), process_sockets() - before))
        return session

    hub, secured_hub = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    files = security.write_configs(tmp_path, secured_hub, roles=bench.SIDE_ROLES)
    with Bus(BusConfig(listen=(hub,))) as receiver, \
            Bus(BusConfig(zenoh_config_file=files[security.ROUTER])) as router:
        receiver.subscribe_fifo("bench/**", 1 << 16)
        router.subscribe_fifo("bench/**", 1 << 16)
        monkeypatch.setattr(zenoh, "open", recording_open)
        assert bench.side_publisher(hub, 0.05, secured_hub=secured_hub, secured_file=str(files["bench_pub"])) == 0
    assert len(opened) == 3  # its Bus, its bare session and its client of the secured side bus
    for eff, sockets in opened[:2]:
        assert eff["scouting/multicast/enabled"] is False
        assert eff["listen/endpoints"] == ["tcp/127.0.0.1:0"] and eff["connect/endpoints"] == [hub]
        assert exposure(sockets) == []
    eff, sockets = opened[2]
    assert eff == {"mode": "client", "listen/endpoints": [], "connect/endpoints": [secured_hub],
                   "scouting/multicast/enabled": False}
    assert exposure(sockets) == []


@pytest.mark.parametrize("mode", ["ours", "bare"])
def test_the_bench_links_publisher_process_stays_on_loopback(mode: str) -> None:
    spec = importlib.util.spec_from_file_location("bench_links", ROOT / "benchmarks" / "bench_links.py")
    bench_links = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_links)
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(hub,))) as receiver:
        sub = receiver.subscribe_fifo("rtp/bench/state" if mode == "ours" else "bare/bench")
        proc = subprocess.Popen([sys.executable, "-c", bench_links.PUBLISHER, str(ROOT), hub, mode, "64", "3", "50"])
        try:
            assert _first(sub, 15.0) is not None  # it is up and publishing (then sleeps 0.5 s before closing)
            sockets = process_sockets(proc.pid)
            assert proc.wait(timeout=20) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert sockets and exposure(sockets) == []


# -- authentication and access control --------------------------------------------------------------------
@pytest.fixture
def secured(tmp_path: Path):
    """A secured bus on a free loopback port: the router plus a session per role (a dict), closed afterwards."""
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    security.write_configs(tmp_path, hub)
    opened: list[Bus] = []

    def open_bus(role: str, **changes) -> Bus:
        base = security.role_bus_config(role, tmp_path, hub)
        extra = tuple(changes.pop("extra", ()))
        bus = Bus(BusConfig(**{**base.__dict__, "extra": base.extra + extra, **changes}))
        opened.append(bus)
        return bus

    try:
        yield hub, tmp_path, open_bus
    finally:
        for bus in reversed(opened):
            bus.close()


def _collect(sub, until_payload: bytes | None = None, timeout_s: float = ARRIVE_S) -> list[tuple[str, bytes]]:
    """Samples of ``sub`` until ``until_payload`` arrived (or the timeout), then for GRACE_S more; without
    ``until_payload`` (the sentinel already arrived elsewhere) for GRACE_S."""
    got: list[tuple[str, bytes]] = []
    deadline = time.monotonic() + timeout_s
    grace_end = None if until_payload is not None else time.monotonic() + GRACE_S
    while True:
        now = time.monotonic()
        if grace_end is None and (now > deadline or any(p == until_payload for _, p in got)):
            grace_end = now + GRACE_S
        if grace_end is not None and now > grace_end:
            return got
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.001)
            continue
        if sample.payload.to_bytes() != PROBE:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))


def test_the_security_router_and_clients_listen_only_on_the_hub(secured) -> None:
    hub, _, open_bus = secured
    before = process_sockets()
    router = open_bus(security.ROUTER)
    for role in security.ROLES:
        open_bus(role)
    new = process_sockets() - before
    assert {(h, p) for _, h, p, state, _ in new if state == LISTEN} == {("127.0.0.1", int(hub.rsplit(":", 1)[1]))}
    assert exposure(new) == []
    assert len(router.session.info.peers_zid()) == 0  # clients, not peers
    assert router.config.warnings() == []


@pytest.mark.parametrize("change", [
    {"extra": (("transport/auth/usrpwd/password", '"wrong"'),)},
    {"extra": (("transport/auth/usrpwd/user", '"mallory"'),)},
    {"zenoh_config_file": None, "mode": "client", "listen": ()},  # no credentials at all
], ids=["wrong-password", "unknown-user", "no-credentials"])
def test_a_client_with_wrong_credentials_cannot_open(secured, change: dict) -> None:
    _, _, open_bus = secured
    open_bus(security.ROUTER)
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        open_bus("puma", **change)
    assert time.monotonic() - t0 < 2.0  # refused at the handshake, no waiting for a timeout


@pytest.mark.parametrize("change", [
    {"extra": (("mode", '"peer"'), ("transport/auth/usrpwd/password", '"wrong"'))},
    {"zenoh_config_file": None, "mode": "peer", "listen": ()},  # a plain peer without credentials
], ids=["peer-wrong-password", "peer-no-credentials"])
def test_a_peer_with_wrong_credentials_opens_alone_and_gets_nothing_through(secured, change: dict) -> None:
    _, _, open_bus = secured
    open_bus(security.ROUTER)
    launcher, puma = open_bus("launcher"), open_bus("puma")
    impostor = open_bus("puma", **change)  # opens (after about 0.5 s), linked to nobody
    assert impostor.session.info.routers_zid() == [] and impostor.session.info.peers_zid() == []
    recorded = launcher.subscribe_fifo("rtp/**")
    spied = impostor.subscribe_fifo("rtp/**")
    genuine, forged = puma.publisher("rtp/puma/state"), impostor.publisher("rtp/puma/state")
    control = launcher.publisher("rtp/launcher/control")
    assert puma.wait_matched(genuine, ARRIVE_S)
    for _ in range(5):
        forged.put(b"forged")
        control.put(b"control")
        genuine.put(b"genuine")
    got = _collect(recorded, until_payload=b"genuine")
    assert ("rtp/puma/state", b"genuine") in got
    assert b"forged" not in {p for _, p in got}  # its puts never arrive
    assert {p for _, p in _collect(spied)} <= {b"forged"}  # nothing from anybody else (its own puts are local)
    assert impostor.session.info.routers_zid() == []  # and it stays alone


def _barrier(pub, sub, timeout_s: float = ARRIVE_S) -> None:
    """Put probes on ``pub`` until ``sub`` sees one: the route between them is up (declarations propagated)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(PROBE)
        sample = _first(sub, 0.05)
        if sample is not None and sample.payload.to_bytes() == PROBE:
            return
    raise AssertionError(f"no route from {pub.key_expr} to the subscriber within {timeout_s} s")


@pytest.mark.parametrize("acl", [True, False], ids=["acl-on", "acl-off-control"])
def test_an_authenticated_puma_gets_only_its_own_keys_through(secured, acl: bool) -> None:
    _, _, open_bus = secured
    open_bus(security.ROUTER, extra=() if acl else (("access_control/enabled", "false"),))
    launcher, workstation, camera = open_bus("launcher"), open_bus("workstation"), open_bus("camera")
    two_link, puma = open_bus("two_link"), open_bus("puma")
    recorded = launcher.subscribe_fifo("rtp/**")
    frames = workstation.subscribe_fifo("rtp/camera/**")
    truth = camera.subscribe_fifo("rtp/two_link/truth")
    puma_frames = puma.subscribe_fifo("rtp/camera/frame")  # a subscription puma is not allowed
    puma_control = puma.subscribe_fifo("rtp/launcher/control")
    state = puma.publisher("rtp/puma/state")
    forged = {k: puma.publisher(k) for k in ("rtp/camera/frame", "rtp/two_link/state", "rtp/two_link/truth")}
    frame = camera.publisher("rtp/camera/frame")
    target_truth = two_link.publisher("rtp/two_link/truth")
    control = launcher.publisher("rtp/launcher/control")
    for pub, sub in ((state, recorded), (frame, frames), (target_truth, truth), (control, puma_control),
                     *(() if acl else ((frame, puma_frames),))):
        _barrier(pub, sub)
    time.sleep(0.05)
    for sub in (recorded, frames, truth, puma_frames, puma_control):
        while sub.try_recv() is not None:  # drop the probes
            pass
    t0 = time.perf_counter()
    for pub in forged.values():
        pub.put(b"forged")
    state.put(b"puma-state")
    frame.put(b"camera-frame")
    target_truth.put(b"two-link-truth")
    control.put(b"start")
    got = _collect(recorded, until_payload=b"puma-state")
    arrived_s = time.perf_counter() - t0
    assert ("rtp/puma/state", b"puma-state") in got and arrived_s < ARRIVE_S
    assert {("rtp/camera/frame", b"camera-frame"), ("rtp/launcher/control", b"start"),
            ("rtp/two_link/truth", b"two-link-truth")} <= set(got)
    assert _collect(puma_control, b"start") == [("rtp/launcher/control", b"start")]  # puma hears the launcher
    leaked = {k for k, p in got if p == b"forged"}
    from_frames = _collect(frames, b"camera-frame")
    at_camera = _collect(truth, b"two-link-truth")
    frames_to_puma = [p for _, p in _collect(puma_frames) if p != b"forged"]  # its own puts are local
    if acl:
        assert leaked == set()  # rtp/camera/frame, rtp/two_link/* from puma: dropped at the router
        assert from_frames == [("rtp/camera/frame", b"camera-frame")]
        assert at_camera == [("rtp/two_link/truth", b"two-link-truth")]
        assert frames_to_puma == []  # the camera's frames do not reach puma
    else:  # the same checks see the leaks once the ACL is off
        assert leaked == set(forged)
        assert ("rtp/camera/frame", b"forged") in from_frames
        assert ("rtp/two_link/truth", b"forged") in at_camera
        assert frames_to_puma == [b"camera-frame"]


def test_an_invalid_access_control_list_fails_the_router_closed(secured) -> None:
    _, _, open_bus = secured
    bad_policy = json.dumps([{"rules": ["no-such-rule"], "subjects": ["puma"]}])
    with pytest.raises(zenoh.ZError, match="does not exist in rules list"):
        open_bus(security.ROUTER, extra=(("access_control/policies", bad_policy),))


# -- the config files -------------------------------------------------------------------------------------
def test_nothing_with_a_password_ships_and_written_files_are_owner_only(tmp_path: Path) -> None:
    generated = {".venv", ".git", "out", ".pytest_cache"}
    shipped = [p for p in ROOT.rglob("*") if p.suffix in (".json5", ".txt") and not generated & set(p.parts)
               and p.is_file() and "password" in p.read_text(errors="replace")]
    assert shipped == []
    paths = security.write_configs(tmp_path / "sec")
    assert (tmp_path / "sec").stat().st_mode & 0o077 == 0
    for path in paths.values():
        assert path.stat().st_mode & 0o077 == 0, path.name  # passwords inside: owner only
    again = security.write_configs(tmp_path / "again")
    assert paths["credentials"].read_text() != again["credentials"].read_text()  # fresh passwords each time
    assert security.security_warnings(tmp_path / "sec") == []
    paths["puma"].chmod(0o644)
    assert security.security_warnings(tmp_path / "sec") == [
        f"{paths['puma']} holds passwords and is readable by others (mode 0644): chmod 600 {paths['puma']}"]


def test_written_configs_load_with_loopback_defaults_and_no_warnings(tmp_path: Path) -> None:
    security.write_configs(tmp_path)
    router = security.role_bus_config(security.ROUTER, tmp_path)
    eff = _effective(router.zenoh_config())
    assert eff == {"mode": "router", "listen/endpoints": [security.DEFAULT_HUB], "connect/endpoints": [],
                   "scouting/multicast/enabled": False}
    dictionary = json.loads(router.zenoh_config().get_json("transport/auth/usrpwd/dictionary_file"))
    assert dictionary == str((tmp_path / "credentials.txt").resolve())  # relative to the file
    acl = json.loads(router.zenoh_config().get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert router.warnings() == []
    for role in security.ROLES:
        config = security.role_bus_config(role, tmp_path)
        eff = _effective(config.zenoh_config())
        assert eff == {"mode": "client", "listen/endpoints": [], "connect/endpoints": [security.DEFAULT_HUB],
                       "scouting/multicast/enabled": False}
        assert json.loads(config.zenoh_config().get_json("transport/auth/usrpwd/user")) == role
        assert config.warnings() == []


def test_a_run_folder_is_checked_before_the_run(tmp_path: Path) -> None:
    assert "no folder" in security.security_dir_problem(tmp_path / "none")
    security.write_configs(tmp_path / "sec")
    assert security.security_dir_problem(tmp_path / "sec") == ""
    (tmp_path / "sec" / "camera.json5").unlink()
    assert security.security_dir_problem(tmp_path / "sec").startswith("camera.json5 missing in")
    run = security.run_security("run", tmp_path / "run_dir", "tcp/127.0.0.1:7447")
    assert run is not None and run.fresh and run.folder == (tmp_path / "run_dir" / "security").resolve()
    assert run.folder.stat().st_mode & 0o777 == 0o700
    assert security.security_dir_problem(run.folder) == ""
    assert security.run_security("off", tmp_path, "tcp/127.0.0.1:7447") is None


def test_each_role_may_put_only_its_own_keys_and_everybody_its_health() -> None:
    acl = security.access_control()
    rules = {r["id"]: r for r in acl["rules"]}
    for role, spec in security.ROLES.items():
        policy = next(p for p in acl["policies"] if p["subjects"] == [role])
        puts = [k for r in policy["rules"] for k in rules[r]["key_exprs"]
                if rules[r]["messages"] == ["put"] and rules[r]["flows"] == ["ingress"]]
        assert puts == list(spec.puts)
        assert f"rtp/{role}/**" in puts  # its own keys, its health among them
    assert security.ROLES["workstation"].puts == ("rtp/workstation/**", "rtp/observer/**")
    assert security.ROLES["launcher"].puts == ("rtp/launcher/**",)
    assert all(r["permission"] == "allow" for r in acl["rules"])


def test_a_zenoh_config_file_is_merged_with_the_loopback_defaults(tmp_path: Path) -> None:
    only_auth = tmp_path / "auth.json5"
    only_auth.write_text('// a comment\n{ transport: { auth: { usrpwd: { user: "u", password: "p" } } } }\n')
    eff = _effective(BusConfig(zenoh_config_file=only_auth, connect=("tcp/127.0.0.1:7000",)).zenoh_config())
    assert eff == {"mode": "peer", "listen/endpoints": ["tcp/127.0.0.1:0"],
                   "connect/endpoints": ["tcp/127.0.0.1:7000"], "scouting/multicast/enabled": False}
    own = tmp_path / "own.json5"
    own.write_text('{ mode: "client", listen: { endpoints: ["tcp/127.0.0.1:7001"] } }')
    config = BusConfig(zenoh_config_file=own, listen=("tcp/127.0.0.1:7002",),
                       extra=(("connect/endpoints", '["tcp/127.0.0.1:7003"]'),)).zenoh_config()
    assert _effective(config)["mode"] == "client"  # the file wins over BusConfig's fields
    assert _effective(config)["listen/endpoints"] == ["tcp/127.0.0.1:7001"]
    assert _effective(config)["connect/endpoints"] == ["tcp/127.0.0.1:7003"]  # extra wins over everything


def test_a_bad_zenoh_config_file_is_a_one_line_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        BusConfig(zenoh_config_file=tmp_path / "missing.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: peer-ish }\n")
    with pytest.raises(ConfigError) as err:
        BusConfig(zenoh_config_file=broken).zenoh_config()
    assert str(err.value).startswith(f"{broken}: not a valid zenoh config") and "\n" not in str(err.value)
    no_dictionary = tmp_path / "router.json5"
    no_dictionary.write_text('{ transport: { auth: { usrpwd: { dictionary_file: "nope.txt" } } } }')
    with pytest.raises(ConfigError, match="transport/auth/usrpwd/dictionary_file: user-password dictionary not"):
        BusConfig(zenoh_config_file=no_dictionary).zenoh_config()


def test_the_generator_refuses_passwords_zenoh_would_misread(tmp_path: Path) -> None:
    for bad in ("", "a:b", " padded", "two\nlines"):
        with pytest.raises(ValueError, match="password"):
            security.write_configs(tmp_path, passwords={**security.random_passwords(), "puma": bad})
    fresh = security.random_passwords()
    assert set(fresh) == set(security.ROLES) and len(set(fresh.values())) == len(fresh)


# -- warnings ---------------------------------------------------------------------------------------------
def test_warnings_name_all_interface_listeners_and_multicast_from_a_file_too(tmp_path: Path) -> None:
    open_file = tmp_path / "open.json5"
    open_file.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7447", "tcp/127.0.0.1:7448"] }, '
                         'scouting: { multicast: { enabled: true } } }')
    warnings = BusConfig(zenoh_config_file=open_file).warnings()
    assert len(warnings) == 2
    assert "all interfaces (tcp/0.0.0.0:7447)" in warnings[0] and "multicast" in warnings[1]


def test_a_bus_prints_its_warnings_when_it_opens(monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture) -> None:
    class FakeSession:  # nothing is opened for real: the config under test would expose the machine
        def close(self) -> None:
            pass

    monkeypatch.setattr(zenoh, "open", lambda config, **kw: FakeSession())
    Bus(BusConfig(listen=("tcp/[::]:7447",), multicast_scouting=True)).close()
    err = capsys.readouterr().err.splitlines()
    assert err == ["warning: zenoh listens on all interfaces (tcp/[::]:7447): anyone on the network can connect",
                   "warning: zenoh multicast scouting is on: scouting packets go out on the external interface"]
    Bus(BusConfig()).close()
    assert capsys.readouterr().err == ""
