"""User/password authentication and access control for the zenoh bus.

The secured bus is a star: one zenoh **router** listens on the hub endpoint (loopback by default) and holds the
user-password dictionary and the access-control list; every process (the three devices, the workstation, the
launcher) joins it as a **client** with its own user name and password and listens on nothing. Clients never
link to each other, so every message passes the router, which is the one place the rules are enforced
(zenoh's ACL filters the messages crossing a node's links by the user name the link authenticated with; a
peer mesh would link peers directly, and the side that opened a link knows no user name for it).

What each role may do (``ROLES``; every other put, subscription, query or liveliness message is denied):

=============  =====================================  ===================================================
role           puts                                   subscribes
=============  =====================================  ===================================================
puma           rtp/puma/** (state, velocity, health)  rtp/launcher/control
two_link       rtp/two_link/**                        rtp/launcher/control
camera         rtp/camera/**                          rtp/puma/truth, rtp/two_link/truth, rtp/launcher/control
workstation    rtp/workstation/**, rtp/observer/**    rtp/camera/**, rtp/launcher/control
launcher       rtp/launcher/**                        rtp/** (the recorder, health of everybody)
=============  =====================================  ===================================================

Every role's health (``rtp/<device>/health``) is under its own prefix. In the router's ACL a role R gets four
rules: ``ingress put`` on its puts, ``ingress declare_subscriber`` on its subscriptions, ``egress put`` on its
subscriptions (what the router delivers to it) and ``egress declare_subscriber`` on rtp/** (so that its
publishers see their subscribers: ``Publisher.matching_status``; without it a publisher never matches).
``default_permission`` is deny. A wrong user name or password fails the link at the handshake: a client's
``zenoh.open`` raises, a peer's opens but stays alone.

Files (``write_configs``; the shipped example is configs/security/): ``router.json5`` (mode router, listens on
the hub, the dictionary and the ACL), ``<role>.json5`` (mode client, the role's user and password, no
listeners; the hub to connect to comes from ``BusConfig.connect``) and ``credentials.txt`` (zenoh's dictionary
format: one ``user:password`` a line). Use them with ``BusConfig(zenoh_config_file=...)`` (``role_bus_config``)::

    python -m rt_pipeline.io.security write DIR [--hub tcp/127.0.0.1:7447] [--random-passwords]
    python -m rt_pipeline.io.security router DIR/router.json5      # the hub, until Ctrl-C

The passwords of ``EXAMPLE_PASSWORDS`` are published examples: write your own set (``--random-passwords``)
before anything runs on a network. The role files hold their password in clear (zenoh's usrpwd needs it), so
they are written readable by their owner only.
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

from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.io.files import write_private
from rt_pipeline.wire import keys

SECURITY_DIR = Path(__file__).resolve().parents[2] / "configs" / "security"
DEFAULT_HUB = "tcp/127.0.0.1:7447"
CREDENTIALS_FILE = "credentials.txt"
ROUTER = "router"


@dataclass(frozen=True)
class Role:
    puts: tuple[str, ...]
    subscribes: tuple[str, ...]


CONTROL = keys.LAUNCHER_CONTROL
ROLES: dict[str, Role] = {
    "puma": Role(("rtp/puma/**",), (CONTROL,)),
    "two_link": Role(("rtp/two_link/**",), (CONTROL,)),
    "camera": Role(("rtp/camera/**",), ("rtp/puma/truth", "rtp/two_link/truth", CONTROL)),
    "workstation": Role(("rtp/workstation/**", "rtp/observer/**"), ("rtp/camera/**", CONTROL)),
    "launcher": Role(("rtp/launcher/**",), ("rtp/**",)),
}
# Published with the project: EXAMPLES ONLY, replace them (--random-passwords) before any run on a network.
EXAMPLE_PASSWORDS: dict[str, str] = {role: f"EXAMPLE-ONLY-{role}-change-me" for role in ROLES}
ANNOUNCE_SUBSCRIBERS = "announce-subscribers"


def access_control(roles: Mapping[str, Role] = ROLES) -> dict:
    """The router's ``access_control`` section: default deny, one subject (user name) and policy per role."""
    rules = [{"id": ANNOUNCE_SUBSCRIBERS, "flows": ["egress"], "messages": ["declare_subscriber"],
              "permission": "allow", "key_exprs": ["rtp/**"]}]
    subjects, policies = [], []
    for name, role in roles.items():
        mine = [(f"{name}-put", "ingress", "put", role.puts),
                (f"{name}-subscribe", "ingress", "declare_subscriber", role.subscribes),
                (f"{name}-receive", "egress", "put", role.subscribes)]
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


def _json5_text(title: str, body: dict, example: bool) -> str:
    lines = [f"// {title}", "// Written by `python -m rt_pipeline.io.security write` (rt_pipeline/io/security.py "
             "documents the rules); regenerate rather than edit."]
    if example:
        lines.append("// EXAMPLE PASSWORDS, published with the project: write your own set "
                     "(--random-passwords) before any run on a network.")
    return "\n".join(lines) + "\n" + json.dumps(body, indent=2) + "\n"


def write_configs(out_dir: str | Path, hub: str = DEFAULT_HUB, passwords: Mapping[str, str] | None = None,
                  roles: Mapping[str, Role] = ROLES) -> dict[str, Path]:
    """Write router.json5, one <role>.json5 per role and credentials.txt into ``out_dir``; their paths by role
    (``"router"``, the role names, ``"credentials"``). ``passwords`` default to ``EXAMPLE_PASSWORDS``."""
    example = passwords is None
    passwords = dict(EXAMPLE_PASSWORDS if passwords is None else passwords)
    for role in roles:
        password = passwords.get(role, "")
        if not password or any(c in password for c in ":\r\n") or password != password.strip():
            raise ValueError(f"role {role!r} needs a password without ':', line breaks or surrounding spaces")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {ROUTER: out / "router.json5", "credentials": out / CREDENTIALS_FILE}
    write_private(paths["credentials"], "".join(f"{role}:{passwords[role]}\n" for role in roles))
    write_private(paths[ROUTER], _json5_text(
        "zenoh router (the bus hub): user/password authentication and the access-control list. The dictionary "
        "path is relative to this file.", router_config(hub, CREDENTIALS_FILE, roles), example))
    for role in roles:
        paths[role] = out / f"{role}.json5"
        write_private(paths[role], _json5_text(
            f"zenoh client of role {role}; connect endpoints come from BusConfig.connect.",
            client_config(role, passwords[role]), example))
    return paths


def random_passwords(roles: Mapping[str, Role] = ROLES) -> dict[str, str]:
    return {role: secrets.token_urlsafe(24) for role in roles}


def role_bus_config(role: str, config_dir: str | Path = SECURITY_DIR, hub: str = DEFAULT_HUB) -> BusConfig:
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
    w.add_argument("--random-passwords", action="store_true", help="fresh random passwords instead of the examples")
    r = sub.add_parser("router", help="run the hub router of a written folder until Ctrl-C")
    r.add_argument("config", help="router.json5")
    args = parser.parse_args(argv)
    if args.command == "write":
        paths = write_configs(args.out_dir, args.hub, random_passwords() if args.random_passwords else None)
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
