"""Zenoh sessions from settings: loopback only by default, routers and TLS by configuration.

Settings are layered, lowest first: sct's safe defaults, a full zenoh JSON5 config file
(``--config``, as zenoh's own tools name it: TLS, user/password authentication and access
control work as zenoh documents them), the ``[bus]`` table of an sct TOML settings file
(``--settings``; any other table or key is refused by name), then the flags
``--mode``, ``--listen ENDPOINT`` and ``--connect ENDPOINT`` (repeatable, as zenoh's own tools
name them).  The safe defaults hold for every key the file leaves out: a peer with multicast
and gossip scouting off, listening and connecting only on the endpoints given (the program's
loopback default where none are): no socket is opened on any other address.  zenoh's own
defaults (multicast scouting on 224.0.0.224, listening on every interface) apply only where
the file sets them explicitly.
"""

from __future__ import annotations

import contextlib
import json
import re
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import zenoh

MODES = ("peer", "client", "router")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``sct serve`` listens and the other programs connect, unless told otherwise."""
_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")
SAFE_DEFAULTS: dict[str, Any] = {
    "mode": "peer",
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
    "scouting/delay": 50,
}
"""sct's settings for keys a zenoh config file leaves out (zenoh reports those as null)."""


class BusError(ValueError):
    """Bad bus settings, or a session that could not be opened with them."""


@dataclass(frozen=True)
class BusSettings:
    mode: str | None = None
    """peer, client or router; None: peer, or what the zenoh config file says."""
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: Path | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    """Extra zenoh config keys (path -> JSON value), applied last (tests use this)."""
    default_listen: tuple[str, ...] = ()
    default_connect: tuple[str, ...] = ()
    """The program's endpoints where neither flags nor the zenoh config file name any."""

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise BusError(f"bus mode {self.mode!r}; allowed: {', '.join(MODES)}")
        for endpoint in (*self.listen, *self.connect):
            if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
                raise BusError(
                    f"endpoint {endpoint!r}; allowed: PROTOCOL/ADDRESS, e.g. {DEFAULT_ENDPOINT}"
                )

    def config(self) -> zenoh.Config:
        """The zenoh config these settings describe."""
        if self.zenoh_config is not None:
            path = Path(self.zenoh_config)
            if not path.is_file():
                raise BusError(f"zenoh config file {str(path)!r} does not exist")
            try:
                conf = zenoh.Config.from_file(str(path))
            except Exception as exc:  # zenoh raises its own error type for a bad file
                raise BusError(f"zenoh config file {str(path)!r}: {one_line(exc)}") from None
        else:
            conf = zenoh.Config()
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/gossip/enabled", "false")
            conf.insert_json5("scouting/delay", "50")
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode is not None or self.zenoh_config is None:
            conf.insert_json5("mode", json.dumps(self.mode or "peer"))
        if self.zenoh_config is not None:
            _keep_safe_defaults(conf)
            listen, connect = self.listen, self.connect
            if not listen and _json(conf, "listen/endpoints") == _ZENOH_DEFAULT_LISTEN:
                listen = self.default_listen
                conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
            if not connect and not _json(conf, "connect/endpoints"):
                connect = self.default_connect
            if listen:
                conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
            if connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        for path_, value in self.overrides.items():
            conf.insert_json5(path_, json.dumps(value))
        return conf

    def with_defaults(self, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> BusSettings:
        """These settings, with default endpoints where none were given (with a zenoh config
        file: where the file names none either)."""
        if self.zenoh_config is not None:
            return replace(self, default_listen=tuple(listen), default_connect=tuple(connect))
        if self.listen or self.connect:
            return self
        return replace(self, listen=tuple(listen), connect=tuple(connect))


_ZENOH_DEFAULT_LISTEN = json.loads(zenoh.Config().get_json("listen/endpoints"))


def _json(conf: zenoh.Config, key: str) -> Any:
    return json.loads(conf.get_json(key))


def _keep_safe_defaults(conf: zenoh.Config) -> None:
    """sct's safe value for each key of :data:`SAFE_DEFAULTS` the file left out."""
    for key, value in SAFE_DEFAULTS.items():
        if _json(conf, key) is None:
            conf.insert_json5(key, json.dumps(value))


@contextmanager
def open_session(settings: BusSettings) -> Iterator[zenoh.Session]:
    """A zenoh session that is always closed (an open one keeps the interpreter alive)."""
    conf = settings.config()
    _check_tls_files(conf)
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        why = one_line(exc)
        if "Unable to connect" in why:
            why += _why_unconnected(conf)
        raise BusError(f"could not open a zenoh session: {why}") from None
    try:
        yield session
    finally:
        session.close()


TLS_FILES = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
)
"""The zenoh config keys that name a TLS file (a CA, a certificate, a private key)."""


def _check_tls_files(conf: zenoh.Config) -> None:
    """Refuse a TLS file the config names that does not exist: zenoh would only say that it
    could not connect."""
    for key in TLS_FILES:
        value = None
        with contextlib.suppress(Exception):  # a key this zenoh does not know
            value = _json(conf, key)
        if isinstance(value, str) and value and not Path(value).is_file():
            raise BusError(
                f"could not open a zenoh session: {key} names {value!r}, which does not "
                "exist (a TLS certificate, key or CA file)"
            )


def _uses_tls(conf: zenoh.Config) -> bool:
    endpoints = []
    for key in ("connect/endpoints", "listen/endpoints"):
        value = _json(conf, key) or []
        values = value.values() if isinstance(value, dict) else [value]
        endpoints += [e for v in values for e in (v if isinstance(v, list) else [v])]
    return any(str(e).startswith(("tls/", "quic/")) for e in endpoints)


def _why_unconnected(conf: zenoh.Config) -> str:
    """What an "Unable to connect" from zenoh may mean with this config (zenoh's log says
    which): the TLS handshake (certificates) where an endpoint is TLS, the user and
    password where the config has them, or nothing listening."""
    causes = []
    if _uses_tls(conf):
        causes.append(
            "the TLS handshake failed (no root_ca_certificate here signs the other side's "
            "certificate, or the host name is not the certificate's)"
        )
    user = _json(conf, "transport/auth/usrpwd/user")
    if user is not None:
        causes.append(f"the other side refused user {user!r} and its password")
    causes.append("nothing listens there")
    return ": " + ", or ".join(causes) + " (zenoh's log, RUST_LOG=zenoh=debug, says which)"


def one_line(exc: BaseException) -> str:
    """A zenoh error as one line, without the Rust source location it ends with."""
    text = " ".join(str(exc).split())
    return re.sub(r" at /\S+\.rs:\d+\.?$", "", text)


def undeclare_all(entities: Iterable[Any]) -> None:
    """Undeclare zenoh entities (subscribers, publishers, queryables, tokens) in the order
    given; errors are ignored, since the session may be closing already."""
    for entity in entities:
        with contextlib.suppress(Exception):
            entity.undeclare()


class Declarations:
    """A context manager that owns the zenoh entities it declares.

    A subclass declares its subscribers, publishers and tokens in :meth:`_open`, appending
    each to ``_declared``; leaving the ``with`` block, or a failure half-way through
    :meth:`_open`, undeclares them, the last declared first.  A subclass with more to release
    extends :meth:`close`, which must stay safe to call twice.
    """

    def __init__(self) -> None:
        self._declared: list[Any] = []

    def _open(self) -> None:
        """Declare this object's entities, appending each to ``_declared``."""

    def __enter__(self) -> Self:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything, the last declared first; safe to call twice."""
        undeclare_all(reversed(self._declared))
        self._declared.clear()


TABLES = ("bus",)
"""The tables an sct TOML settings file may hold."""
BUS_KEYS = ("mode", "listen", "connect", "zenoh_config")


def load_toml(path: Path | None) -> dict[str, Any]:
    """The sct settings file at ``path`` ({} for None), every table in it known."""
    if path is None:
        return {}
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise BusError(f"settings file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise BusError(f"settings file {str(path)!r} is a folder") from None
    except tomllib.TOMLDecodeError as exc:
        hint = " (a zenoh JSON5 config goes with --config)" if _looks_json(path) else ""
        raise BusError(f"settings file {str(path)!r} is not valid TOML{hint}: {exc}") from None
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise BusError(
            f"settings file {str(path)!r}: unknown table(s) or key(s) "
            f"{', '.join(f'[{name}]' for name in unknown)}; allowed: "
            + ", ".join(f"[{name}]" for name in TABLES)
        )
    return data


def _looks_json(path: Path) -> bool:
    try:
        head = path.read_text(errors="replace").lstrip()
    except OSError:
        return False
    return head.startswith(("{", "//", "/*"))


def _looks_sct_toml(path: Path) -> bool:
    """A file given as a zenoh config that is sct's TOML settings instead."""
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return False
    return bool(set(data) & set(TABLES))


def _strings(table: dict[str, Any], key: str) -> tuple[str, ...]:
    value = table.get(key, [])
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise BusError(f"[bus] {key} = {value!r}; allowed: a list of endpoint strings")
    return tuple(value)


def settings_from(
    *,
    settings: Path | None = None,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    zenoh_config: Path | None = None,
) -> BusSettings:
    """Bus settings from the ``[bus]`` table of the sct TOML file ``settings`` overridden by
    the flags' values (``--mode``, ``--listen``, ``--connect``, ``--config``; None or empty:
    not given).  :class:`BusError` names a bad setting."""
    table = load_toml(settings).get("bus", {})
    if not isinstance(table, dict):
        raise BusError("the [bus] entry of the settings file must be a table")
    unknown = set(table) - set(BUS_KEYS)
    if unknown:
        raise BusError(
            f"unknown [bus] setting(s) {', '.join(sorted(unknown))}; allowed: "
            + ", ".join(BUS_KEYS)
        )
    mode = mode or table.get("mode")
    if mode is not None and not isinstance(mode, str):
        raise BusError(f"[bus] mode = {mode!r}; allowed: {', '.join(MODES)}")
    listening = tuple(listen or _strings(table, "listen"))
    connecting = tuple(connect or _strings(table, "connect"))
    zconf = zenoh_config or table.get("zenoh_config")
    if zconf is not None and not isinstance(zconf, str | Path):
        raise BusError(f"[bus] zenoh_config = {zconf!r}; allowed: a file path")
    if zenoh_config is not None and _looks_sct_toml(Path(zenoh_config)):
        raise BusError(
            f"--config {str(zenoh_config)!r} is an sct TOML settings file; --config takes "
            "a zenoh JSON5 config, sct's settings go with --settings"
        )
    return BusSettings(
        mode=None if mode is None else str(mode),
        listen=listening,
        connect=connecting,
        zenoh_config=None if zconf is None else Path(zconf),
    )
