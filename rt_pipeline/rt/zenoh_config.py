"""One zenoh session config for every process of a run: our loopback settings, over a user's zenoh file.

``session_config(settings, file)`` starts from the zenoh JSON5 (or JSON/YAML) file when one is given, applies
each of ``settings`` (``rt_pipeline.wire.qos.session_settings``: mode, listen and connect endpoints, multicast
scouting, shared memory) that the file leaves at zenoh's default, then ``overrides`` whatever the file says. A
relative ``transport/auth/usrpwd/dictionary_file`` in the file is taken relative to the file's folder (zenoh
itself would read it relative to the working directory). Used by the workstation's bus and by the emulated
devices, so a secured run's role files (``rt_pipeline.io.security``) mean the same to both.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path

import zenoh

from rt_pipeline.errors import ConfigError

DICTIONARY_KEY = "transport/auth/usrpwd/dictionary_file"


def zenoh_error_text(exc: BaseException) -> str:
    """zenoh's message of ``exc`` without the Rust source location it ends with."""
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()


def open_error(connect: tuple[str, ...], exc: BaseException) -> str:
    """One line for a session zenoh would not open: where, zenoh's reason, and what that usually means."""
    text = zenoh_error_text(exc)
    hint = " (a wrong user name or password, or no router listening there)" if "Unable to connect" in text else ""
    return f"cannot join the bus at {', '.join(connect)}: {text}{hint}"


def load_zenoh_file(path: str | Path) -> zenoh.Config:
    """A zenoh config file, its dictionary path resolved; problems raised as one-line ``ConfigError``s naming
    the file (and key)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "zenoh config file not found")
    try:
        config = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh.ZError; the message names the line and what is wrong
        raise ConfigError(path, "", f"not a valid zenoh config: {zenoh_error_text(exc)}") from None
    dictionary = json.loads(config.get_json(DICTIONARY_KEY))
    if dictionary is not None:
        resolved = (path.parent / dictionary).resolve()
        if not resolved.is_file():
            raise ConfigError(path, DICTIONARY_KEY, f"user-password dictionary not found: {resolved}")
        config.insert_json5(DICTIONARY_KEY, json.dumps(str(resolved)))
    return config


def session_config(settings: Iterable[tuple[str, str]], file: str | Path | None = None,
                   overrides: Iterable[tuple[str, str]] = ()) -> zenoh.Config:
    """The effective config: ``file`` (if any), ``settings`` for the keys it leaves at zenoh's default, then
    ``overrides``; every value is a (key, JSON5 text) pair for ``zenoh.Config.insert_json5``."""
    if file is None:
        config = zenoh.Config()
        for key, value in settings:
            config.insert_json5(key, value)
    else:
        config = load_zenoh_file(file)
        stock = zenoh.Config()
        for key, value in settings:
            if config.get_json(key) == stock.get_json(key):  # the file leaves it at zenoh's default
                config.insert_json5(key, value)
    for key, value in overrides:
        config.insert_json5(key, value)
    return config
