"""What the service accepts from the bus: limits on every message, with safe defaults.

Anyone who can publish on the bus can send the service anything, so every inbound message is
checked against these limits while it is decoded, before anything is built from it: the
payload's size first, then its shape (a map of scalars, lists of scalars and maps of those:
at most three levels deep, every integer within the database's 64-bit range), then per kind
the sizes the model would allocate (actions, sensor values, history lengths and the key
space they span), the run's ``config`` (size, keys, value types) and an observation's ``raw``.
A message over a limit is rejected with its reason; it never reaches the log.

The service's own resources have limits too: how many agents it holds in memory, how long an
idle one stays there, and after how long a silent run counts as abandoned.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, fields

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1


@dataclass(frozen=True)
class Limits:
    """Limits on inbound messages and on the service's memory (see the module docstring)."""

    max_payload: int = 64 * 1024
    """Bytes of one inbound message."""
    max_actions: int = 4096
    """A run's ``n_actions``."""
    max_sensors: int = 1 << 16
    """A run's ``n_sensors``."""
    max_histories: int = 8
    """How many history lengths a run may ask for."""
    max_history: int = 32
    """The longest history length."""
    max_key_bits: int = 62
    """The SMC key space of a run (sum over h of S**(h+1) * A**(h+1) * S keys) must be below
    2**max_key_bits, so that every key fits the log's and numpy's 64-bit integers."""
    max_config: int = 16 * 1024
    """Bytes of a run's ``config`` (MessagePack-encoded)."""
    max_config_keys: int = 64
    """Keys of a run's ``config``."""
    max_raw: int = 256
    """Values in an observation's ``raw``."""
    max_live_agents: int = 1000
    """Running agents the service holds in memory at once; a new run beyond them is refused
    while none is idle enough to leave memory."""
    idle_after_s: float = 300.0
    """An agent that sent nothing for this long leaves memory (it comes back from the log on
    its next message); 0: never."""
    abandon_after_s: float = 24 * 3600.0
    """A run that sent nothing for this long is ended by the service (an ``end`` event in
    the log, marked abandoned in the state reply); 0: never."""
    runs_per_key_s: float = 10.0
    """New runs a second one agent key may start, on average (0: no limit)."""
    runs_burst: int = 50
    """New runs an agent key (or a peer) may start at once, before the rate holds."""
    runs_per_peer_s: float = 100.0
    """New runs a second one bus peer may start, over all keys (0: no limit)."""
    peer_runs_burst: int = 1000
    """New runs a peer may start at once (a fleet's start), before its rate holds."""
    state_per_peer_s: float = 5.0
    """State queries a second one bus peer may ask (0: no limit); more are not answered."""
    max_memory: int = 0
    """Bytes the service process may hold (resident); beyond them new runs are refused
    (0: no limit)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
                raise ValueError(f"limit {f.name} is {value!r}; allowed: a number >= 0")
        for name in ("runs_burst", "peer_runs_burst"):
            if getattr(self, name) < 1:
                raise ValueError(f"limit {name} is {getattr(self, name)}; allowed: at least 1")
        if not 1 <= self.max_key_bits <= 63:
            raise ValueError(f"limit max_key_bits is {self.max_key_bits}; allowed: 1..63")


DEFAULT_LIMITS = Limits()


def key_space(n_actions: int, n_sensors: int, histories: tuple[int, ...]) -> int:
    """The number of SMC keys a model of these sizes spans (see ``sct_model.context``)."""
    return sum(n_sensors ** (h + 1) * n_actions ** (h + 1) * n_sensors for h in histories)


class Buckets:
    """A token bucket per key (an agent, a peer): ``rate`` tokens a second, at most ``burst``
    saved up; :meth:`take` spends one where there is one.  Pure: the clock is the caller's.
    At most ``max_keys`` buckets are kept; a key beyond them takes the place of the one
    heard of least recently (a full bucket again: a flood of new keys cannot grow memory,
    and each key's own rate still holds within the keys it keeps)."""

    def __init__(self, rate: float, burst: float, max_keys: int = 1 << 14) -> None:
        if rate < 0 or burst < 1 or max_keys < 1:
            raise ValueError(f"rate {rate}, burst {burst}; allowed: rate >= 0, burst >= 1")
        self.rate, self.burst, self.max_keys = rate, burst, max_keys
        self._buckets: OrderedDict[str, list[float]] = OrderedDict()

    def take(self, key: str, now: float) -> bool:
        """Spend a token of ``key`` (True), or find none (False); rate 0: no limit."""
        if self.rate <= 0:
            return True
        bucket = self._buckets.get(key)
        if bucket is None:
            bucket = self._buckets[key] = [self.burst, now]
            while len(self._buckets) > self.max_keys:
                self._buckets.popitem(last=False)
        else:
            self._buckets.move_to_end(key)
            bucket[0] = min(self.burst, bucket[0] + (now - bucket[1]) * self.rate)
            bucket[1] = now
        if bucket[0] < 1:
            return False
        bucket[0] -= 1
        return True

    def __len__(self) -> int:
        return len(self._buckets)
