"""The service's action publishers, one per agent, declared on first use."""

from __future__ import annotations

import zenoh

from sct_model.events import ActionEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import undeclare_all


class Publishers:
    """Publishes each action on ``sct/<agent>/action`` (blocking, never dropped)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._by_agent: dict[str, zenoh.Publisher] = {}

    def put(self, action: ActionEvent) -> None:
        pub = self._by_agent.get(action.agent)
        if pub is None:
            pub = self._by_agent[action.agent] = self.session.declare_publisher(
                protocol.key(action.agent, "action"),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        pub.put(protocol.encode_event(action))

    def close(self) -> None:
        """Undeclare them all; safe to call twice."""
        undeclare_all(list(self._by_agent.values()))
        self._by_agent.clear()
