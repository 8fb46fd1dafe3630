"""The history-length sweep at its quick size: log-loss per smoothing, recognition, a verified
log."""

from __future__ import annotations

import math

import pytest

from sensorimotor.experiments.history import HistorySettings
from tests.experiments.conftest import Run
from tests.services.test_verify_logs import verified


def test_longer_histories_need_smoothing_and_the_chain_never_pays_an_unseen_context(
    quick: Run, capsys: pytest.CaptureFixture[str]
) -> None:
    res = quick("history")
    rows = res["summary"]["checkpoints"]
    assert [r["steps"] for r in rows] == [300, 1_200]
    for row in rows:
        b = {k: v["mean"] for k, v in row["bits"].items()}
        # early, a long context is mostly unseen: add-1/2 at h = 3 is worse than at h = 1
        assert b["kt3"] > b["kt1"]
        # the chain backs off to shorter contexts where a long one is unseen
        assert b["chain3"] < b["kt3"] and b["chain3"] < math.log2(5)
        assert row["best"]["chain"] in ("chain1", "chain2", "chain3")
        d = row["mixture_minus"][row["best"]["chain"]]
        assert d["n"] == 2
        assert d["mean"] == pytest.approx(b["mixture"] - b[row["best"]["chain"]])
        rec = row["recognition"]
        assert set(rec) == {"sensor", "smc1", "smc2", "smc3"}
        assert all(0.0 <= v["mean"] <= 1.0 for v in rec.values())
    assert verified(res["log"], capsys)["share"] == 1.0


def test_history_settings_refuse_checkpoints_that_overlap() -> None:
    with pytest.raises(ValueError, match="increasing"):
        HistorySettings(checkpoints=(10_000, 5_000)).total_steps()
    with pytest.raises(ValueError, match="fit between"):
        HistorySettings(checkpoints=(1_000, 1_500), test_steps=1_000).total_steps()
