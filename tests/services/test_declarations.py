"""bus.Declarations: what a ``with`` block declares is undeclared when it ends, or when
declaring fails half-way, and closing twice is harmless."""

from __future__ import annotations

import pytest
import zenoh

from sensorimotor.services.bus import Declarations
from tests.waiting import tokens

KEY = "sct/live/test"


class _Tokens(Declarations):
    """Declares the tokens ``names`` under ``sct/live/test``; fails after them if told to."""

    def __init__(self, session: zenoh.Session, names: list[str], *, fail: bool = False) -> None:
        super().__init__()
        self.session = session
        self.names = names
        self.fail = fail

    def _open(self) -> None:
        for name in self.names:
            self._declared.append(self.session.liveliness().declare_token(f"{KEY}/{name}"))
        if self.fail:
            raise RuntimeError("declaring failed")


def test_the_tokens_live_in_the_block_and_go_with_it(session: zenoh.Session) -> None:
    with _Tokens(session, ["a", "b"]) as declared:
        assert sorted(tokens(session, f"{KEY}/**")) == [f"{KEY}/a", f"{KEY}/b"]
    assert tokens(session, f"{KEY}/**") == []
    declared.close()  # a second close finds nothing left to undeclare
    assert declared._declared == []


def test_a_failure_half_way_undeclares_what_was_declared(session: zenoh.Session) -> None:
    declared = _Tokens(session, ["a"], fail=True)  # held: a dropped token goes by itself
    with pytest.raises(RuntimeError, match="declaring failed"), declared:
        pass
    assert tokens(session, f"{KEY}/**") == []
