"""User/password authentication and access control for the zenoh bus.

The secured bus is a star: one zenoh **router** listens on the hub endpoint (loopback by default) and holds the
user-password dictionary and the access-control list; every process (the three devices, the workstation, the
launcher) joins it as a **client** with its own user name and password and listens on nothing. Clients never
link to each other, so every message passes the router, which is the one place the rules are enforced
(zenoh's ACL filters the messages crossing a node's links by the user name the link authenticated with; a
peer mesh would link peers directly, and the side that opened a link knows no user name for it).

What each role may do (``ROLES``; every other put, subscription, query or liveliness message is denied):

=============  =====================================  ==============================================================
role           puts                                   subscribes
=============  =====================================  ==============================================================
puma           rtp/puma/** (state, velocity, health)  rtp/launcher/{control, config, clock}
two_link       rtp/two_link/**                        rtp/launcher/{control, config, clock}
camera         rtp/camera/**                          rtp/puma/truth, rtp/two_link/truth, rtp/launcher/{same}
workstation    rtp/workstation/**, rtp/observer/**    rtp/camera/**, rtp/launcher/{control, config, clock}
launcher       rtp/launcher/**                        rtp/** (the recorder, health of everybody)
=============  =====================================  ==============================================================

Every role's health (``rtp/<device>/health``) is under its own prefix. In the router's ACL a role R gets four
rules: ``ingress put`` on its puts, ``ingress declare_subscriber`` on its subscriptions, ``egress put`` on its
subscriptions (what the router delivers to it) and ``egress declare_subscriber`` on what any role subscribes
to (so that its publishers see their subscribers: ``Publisher.matching_status``; without it a publisher never matches).
``default_permission`` is deny. A wrong user name or password fails the link at the handshake: a client's
``zenoh.open`` raises, a peer's opens but stays alone.

Files (``write_configs``): ``router.json5`` (mode router, listens on the hub, the dictionary and the ACL),
``<role>.json5`` (mode client, the role's user and password, no listeners; the hub to connect to comes from
``BusConfig.connect``) and ``credentials.txt`` (zenoh's dictionary format: one ``user:password`` a line), each
with fresh random passwords unless given, written readable by their owner only (the role files hold their
password in clear: zenoh's usrpwd needs it). Nothing with a password ships with the project. Use them with
``BusConfig(zenoh_config_file=...)`` (``role_bus_config``)::

    python -m rt_pipeline.io.security write DIR [--hub tcp/127.0.0.1:7447]
    python -m rt_pipeline.io.security router DIR/router.json5      # the hub, until Ctrl-C

``rtp run`` secures its bus this way by default (``bus.security = "run"``: a folder made for each run, the
launcher's session the router; ``run_security``), or with a folder written as above (``bus.security = DIR``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import secrets
import signal
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from rt_pipeline.errors import ConfigError
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.io.files import write_private
from rt_pipeline.rt.zenoh_config import load_zenoh_file
from rt_pipeline.wire import keys

DEFAULT_HUB = "tcp/127.0.0.1:7447"
CREDENTIALS_FILE = "credentials.txt"
ROUTER = "router"


@dataclass(frozen=True)
class Role:
    puts: tuple[str, ...]
    subscribes: tuple[str, ...]


CONTROL, CONFIG, CLOCK = keys.LAUNCHER_CONTROL, keys.LAUNCHER_CONFIG, keys.LAUNCHER_CLOCK
ROLES: dict[str, Role] = {
    "puma": Role(("rtp/puma/**",), (CONTROL, CONFIG, CLOCK)),
    "two_link": Role(("rtp/two_link/**",), (CONTROL, CONFIG, CLOCK)),
    "camera": Role(("rtp/camera/**",), ("rtp/puma/truth", "rtp/two_link/truth", CONTROL, CONFIG, CLOCK)),
    "workstation": Role(("rtp/workstation/**", "rtp/observer/**"), ("rtp/camera/**", CONTROL, CONFIG, CLOCK)),
    "launcher": Role(("rtp/launcher/**",), ("rtp/**",)),
}
ANNOUNCE_SUBSCRIBERS = "announce-subscribers"


def access_control(roles: Mapping[str, Role] = ROLES) -> dict:
    """The router's ``access_control`` section: default deny, one subject (user name) and policy per role."""
    announced = sorted({key for role in roles.values() for key in role.subscribes})
    rules = [{"id": ANNOUNCE_SUBSCRIBERS, "flows": ["egress"], "messages": ["declare_subscriber"],
              "permission": "allow", "key_exprs": announced}]
    subjects, policies = [], []
    for name, role in roles.items():
        mine = [rule for rule in ((f"{name}-put", "ingress", "put", role.puts),
                                  (f"{name}-subscribe", "ingress", "declare_subscriber", role.subscribes),
                                  (f"{name}-receive", "egress", "put", role.subscribes))
                if rule[3]]  # zenoh refuses a rule on no key expression
        rules += [{"id": rule_id, "flows": [flow], "messages": [message], "permission": "allow",
                   "key_exprs": list(key_exprs)} for rule_id, flow, message, key_exprs in mine]
        subjects.append({"id": name, "usernames": [name]})
        policies.append({"id": name, "rules": [r[0] for r in mine] + [ANNOUNCE_SUBSCRIBERS], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(hub: str = DEFAULT_HUB, dictionary_file: str = CREDENTIALS_FILE,
                  roles: Mapping[str, Role] = ROLES) -> dict:
    """The hub: a router on ``hub`` that authenticates every link against the dictionary and enforces the ACL."""
    return {
        "mode": "router",
        "listen": {"endpoints": [hub]},
        "connect": {"endpoints": []},
        # no multicast, no gossip (the topology is the star, nothing to discover); no scouting pause at open
        "scouting": {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": access_control(roles),
    }


def client_config(role: str, password: str) -> dict:
    """A process of ``role``: a client of the router, authenticated as ``role``, listening on nothing."""
    return {
        "mode": "client",
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": role, "password": password}}},
    }


def _json5_text(title: str, body: dict) -> str:
    lines = [f"// {title}", "// Written by `python -m rt_pipeline.io.security write` (rt_pipeline/io/security.py "
             "documents the rules); regenerate rather than edit. Holds or names passwords: keep it mode 0600."]
    return "\n".join(lines) + "\n" + json.dumps(body, indent=2) + "\n"


def write_configs(out_dir: str | Path, hub: str = DEFAULT_HUB, passwords: Mapping[str, str] | None = None,
                  roles: Mapping[str, Role] = ROLES) -> dict[str, Path]:
    """Write router.json5, one <role>.json5 per role and credentials.txt into ``out_dir`` (files 0600); their
    paths by role (``"router"``, the role names, ``"credentials"``). ``passwords`` default to fresh random ones."""
    passwords = dict(random_passwords(roles) if passwords is None else passwords)
    for role in roles:
        password = passwords.get(role, "")
        if not password or any(c in password for c in ":\r\n") or password != password.strip():
            raise ValueError(f"role {role!r} needs a password without ':', line breaks or surrounding spaces")
    out = Path(out_dir)
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    paths = {ROUTER: out / "router.json5", "credentials": out / CREDENTIALS_FILE}
    write_private(paths["credentials"], "".join(f"{role}:{passwords[role]}\n" for role in roles))
    write_private(paths[ROUTER], _json5_text(
        "zenoh router (the bus hub): user/password authentication and the access-control list. The dictionary "
        "path is relative to this file.", router_config(hub, CREDENTIALS_FILE, roles)))
    for role in roles:
        paths[role] = out / f"{role}.json5"
        write_private(paths[role], _json5_text(
            f"zenoh client of role {role}; connect endpoints come from BusConfig.connect.",
            client_config(role, passwords[role])))
    return paths


def random_passwords(roles: Mapping[str, Role] = ROLES) -> dict[str, str]:
    return {role: secrets.token_urlsafe(24) for role in roles}


RUN_SECURITY_DIR = "security"
RUN_ROLES = ("puma", "two_link", "camera", "workstation")  # the processes a run starts or admits


@dataclass(frozen=True)
class RunSecurity:
    """A run's secured bus: the folder of its router file and role files (``write_configs``).

    The launcher's own session is the router (``router_bus``), listening on the run's hub whatever endpoint the
    folder's router.json5 names; each process joins with ``--zenoh-config role_file(ROLE)``."""

    folder: Path
    fresh: bool  # made for this run (setting "run"), not a user's folder

    def router_bus(self, hub: str) -> BusConfig:
        return BusConfig(zenoh_config_file=str(self.folder / "router.json5"),
                         extra=(("listen/endpoints", json.dumps([hub])),))

    def role_file(self, role: str) -> Path:
        return self.folder / f"{role}.json5"


def run_security(setting: str, run_dir: str | Path, hub: str) -> RunSecurity | None:
    """The run's security from ``bus.security``: None for "off"; for "run", fresh random passwords written into
    RUN_DIR/security (folder 0700, files 0600); otherwise the user's folder as it is."""
    if setting == "off":
        return None
    if setting != "run":
        return RunSecurity(Path(setting).resolve(), fresh=False)
    folder = Path(run_dir) / RUN_SECURITY_DIR
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    folder.chmod(0o700)
    write_configs(folder, hub=hub)
    return RunSecurity(folder.resolve(), fresh=True)


def security_dir_problem(folder: str | Path) -> str:
    """Why ``folder`` cannot secure a run ("" when it can): it must hold router.json5 (a valid zenoh file
    whose dictionary exists) and a role file per process of a run."""
    path = Path(folder)
    if not path.is_dir():
        return f"no folder {path.resolve()}"
    missing = [name for name in ("router.json5", *(f"{role}.json5" for role in RUN_ROLES))
               if not (path / name).is_file()]
    if missing:
        return (f"{', '.join(missing)} missing in {path.resolve()} (write a folder with "
                "`python -m rt_pipeline.io.security write DIR`)")
    try:
        load_zenoh_file(path / "router.json5")
    except ConfigError as exc:
        return str(exc)
    return ""


def security_warnings(folder: str | Path) -> list[str]:
    """Files of a security folder that hold passwords and that others can read: one warning each."""
    path = Path(folder)
    out = []
    for name in sorted(p.name for p in path.iterdir() if p.suffix in (".json5", ".txt")):
        mode = (path / name).stat().st_mode & 0o777
        if mode & 0o077:
            out.append(f"{path / name} holds passwords and is readable by others (mode {mode:04o}): "
                       f"chmod 600 {path / name}")
    return out


def role_bus_config(role: str, config_dir: str | Path, hub: str = DEFAULT_HUB) -> BusConfig:
    """The BusConfig of ``role`` (or the router) from a folder written by ``write_configs``."""
    if role != ROUTER and role not in ROLES:
        raise ValueError(f"unknown role {role!r} (allowed: {ROUTER}, {', '.join(ROLES)})")
    path = Path(config_dir) / f"{role}.json5"
    if role == ROUTER:
        return BusConfig(zenoh_config_file=str(path))
    return BusConfig(connect=(hub,), zenoh_config_file=str(path))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rt_pipeline.io.security", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    w = sub.add_parser("write", help="write router.json5, <role>.json5 and credentials.txt into a folder")
    w.add_argument("out_dir")
    w.add_argument("--hub", default=DEFAULT_HUB, help=f"the router's listen endpoint (default {DEFAULT_HUB})")
    r = sub.add_parser("router", help="run the hub router of a written folder until Ctrl-C")
    r.add_argument("config", help="router.json5")
    args = parser.parse_args(argv)
    if args.command == "write":
        paths = write_configs(args.out_dir, args.hub)
        for name, path in paths.items():
            print(f"{name:12s} {path}")
        return 0
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with Bus(BusConfig(zenoh_config_file=args.config)):
        print("READY", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
