"""The experiments' figures as PNG files, drawn from their JSON results alone.

The only module of the project that imports matplotlib (the optional extra ``figures``:
``pip install 'sensorimotor[figures]'``); without it :func:`draw` raises :class:`FiguresUnavailable`
with that advice, and the experiments still write their numbers and logs. Every function takes
the results dict an experiment returned (or read back from its JSON file), so figures can be
redrawn without running anything (``sct experiment NAME --replot``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FiguresUnavailable", "draw"]

Results = dict[str, Any]

OBJECT_RGB = {
    "pole": (0.85, 0.15, 0.15),
    "wall": (0.15, 0.3, 0.85),
    "both": (0.55, 0.2, 0.65),
    "none": (0.45, 0.45, 0.45),
}
CLASS_COLOURS = ("tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown")
PAPER_COLOURS = {"can": "tab:blue", "box": "tab:green"}
"""Fig. 5 and 6: "blue: can, green: box"."""


def _colour(label: str, index: int) -> str:
    return PAPER_COLOURS.get(label, CLASS_COLOURS[(index + 2) % len(CLASS_COLOURS)])


STRATEGY_COLOURS = {"schema": "tab:gray", "count": "tab:red"}


class FiguresUnavailable(ImportError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise FiguresUnavailable(
            "figures need matplotlib, the optional extra 'figures': "
            "pip install 'sensorimotor[figures]' (the numbers and the log were written anyway)"
        ) from exc
    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    return path


# -- fig3 -----------------------------------------------------------------------------------
def _fig3b(res: Results, out: Path) -> Path:
    plt = _pyplot()
    panels = res["figure"]["panels"]
    p = np.array(panels["p"], dtype=float)
    where = panels["where"]
    actions = ("little left", "hard left", "little right", "hard right")
    n_a, n_s = p.shape[0], p.shape[1]
    fig, axes = plt.subplots(1, n_a, figsize=(3.2 * n_a, 3.4))
    for a, ax in enumerate(np.atleast_1d(axes)):
        img = np.ones((n_s, n_s, 3))
        for s in range(n_s):
            for s2 in range(n_s):
                kind = where[a][s][s2]
                if not kind:
                    continue
                rgb = np.array(OBJECT_RGB[kind])
                strength = 0.25 + 0.75 * p[a, s, s2]
                img[s, s2] = 1 - strength * (1 - rgb)
                ax.text(s2, s, f"{p[a, s, s2]:.2f}", ha="center", va="center", fontsize=7)
        ax.imshow(img, origin="lower")
        ax.set_title(actions[a] if a < len(actions) else f"a={a}")
        ax.set_xlabel("s(t+1)")
        ax.set_xticks(range(n_s), [str(k + 1) for k in range(n_s)])
        ax.set_yticks(range(n_s), [str(k + 1) for k in range(n_s)])
        if a == 0:
            ax.set_ylabel("s(t)")
    handles = [
        plt.Rectangle((0, 0), 1, 1, color=OBJECT_RGB[k]) for k in ("pole", "wall", "both", "none")
    ]
    fig.legend(
        handles,
        ["pole only", "wall only", "both", "no object in view"],
        loc="lower center",
        ncol=4,
        bbox_to_anchor=(0.5, -0.08),
    )
    fig.suptitle(
        f"Fig. 3b: p^1(s(t+1) | s(t), a) after the exploration (seed {res['figure']['seed']}; "
        "marginalised over s(t-1), a(t-1); paper's values 1..5)"
    )
    return _save(fig, out / "fig3b.png")


def _fig3c(res: Results, out: Path) -> Path:
    plt = _pyplot()
    hs = res["figure"]["histories"]
    rows = res["figure"]["specificity"]
    mean = [r["mean"] for r in rows]
    sd = [r["sd"] or 0.0 for r in rows]
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    ax.bar([str(h) for h in hs], mean, yerr=sd, color="tab:purple", alpha=0.8, capsize=4)
    ax.set_xlabel("history length h")
    ax.set_ylabel("object-specific share of SMCs")
    lo = min(m - s for m, s in zip(mean, sd, strict=True))
    ax.set_ylim(max(0.0, lo - 0.05), 1.0)
    n = rows[0]["n"]
    ax.set_title(f"Fig. 3c: object-specific SMCs (mean ± sd, {n} seeds)")
    return _save(fig, out / "fig3c.png")


def _fig3d(res: Results, out: Path) -> Path:
    plt = _pyplot()
    follow = res["figure"]["follow"]
    series = follow["series"]
    heading = np.array(series["heading"])
    pole = np.array(series["pole_angle"])
    pole[1:][np.abs(np.diff(pole)) > math.pi] = np.nan  # no line across the wrap at ±pi
    t = np.arange(len(heading))
    fig, ax = plt.subplots(figsize=(9, 3.6))
    lo, hi = res["figure"]["wall_span"]
    ax.axhspan(lo, hi, color="tab:blue", alpha=0.12, label="wall")
    for a, b in follow["passes"]:
        ax.axvspan(a, b, color="tab:orange", alpha=0.15)
    ax.plot(t, pole, color="tab:red", lw=1.5, label="pole angle")
    ax.plot(t, heading, ".", color="k", ms=2, label="agent's orientation")
    ax.axvline(0, color="k", ls=":", lw=0.8)
    ax.text(0, -math.pi, "t0 ", va="bottom", ha="right")
    if follow["t1"] is not None:
        ax.axvline(follow["t1"], color="k", ls="--", lw=0.8)
        ax.text(follow["t1"], -math.pi, " t1", va="bottom", ha="left")
    ax.set_ylim(-math.pi, math.pi)
    ax.set_xlabel("step")
    ax.set_ylabel("angle (rad)")
    share = follow["in_view_share"]
    ax.set_title(
        "Fig. 3d: object following (hierarchical strategy); shaded: the pole passes the wall; "
        + (f"pole in view {100 * share:.0f} % of the steps after t1" if share is not None else "")
    )
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, out / "fig3d.png")


def fig3(res: Results, out: Path) -> list[Path]:
    return [_fig3b(res, out), _fig3c(res, out), _fig3d(res, out)]


# -- fig4 -----------------------------------------------------------------------------------
def fig4(res: Results, out: Path) -> list[Path]:
    plt = _pyplot()
    f = res["figure"]
    p = np.array(f["p"], dtype=float)  # [object, arm, a, s, s']
    n = np.array(f["n"], dtype=float)
    can, box = f["labels"].index("can"), f["labels"].index("box")
    arms, actions = f["arm_states"], f["actions"]
    fig, axes = plt.subplots(len(arms), len(actions), figsize=(1.6 * len(actions), 1.7 * len(arms)))
    for r in range(len(arms)):
        for a in range(len(actions)):
            ax = axes[r][a]
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(actions[a], fontsize=8)
            if a == 0:
                ax.set_ylabel(arms[r], fontsize=8)
            if n[:, r, a].sum() == 0:
                ax.set_facecolor("0.92")
                continue
            img = np.ones((*p.shape[-2:], 3))
            pc, pb = p[can, r, a], p[box, r, a]
            img[..., 0] -= 0.9 * pc  # the can in cold colours
            img[..., 1] -= 0.6 * pc + 0.6 * pb
            img[..., 2] -= 0.9 * pb  # the box in warm colours
            ax.imshow(np.clip(img, 0, 1), origin="lower")
    fig.suptitle(
        f"Fig. 4: p_o^1(s(t+1) | s(t), a) by arm state (rows) and action (columns), seed "
        f"{f['seed']}; blue: can, red: box, dark: both; grey: impossible; x: s(t+1), y: s(t)"
    )
    return [_save(fig, out / "fig4.png")]


# -- fig5 -----------------------------------------------------------------------------------
def fig5(res: Results, out: Path) -> list[Path]:
    plt = _pyplot()
    f = res["figure"]
    shown = f["presentations"]
    labels = f["labels"]
    hs = sorted(shown[0]["belief"], key=int) if shown else []
    L = f["presentation_steps"]
    fig, axes = plt.subplots(len(hs), 1, figsize=(8, 2.1 * len(hs)), sharex=True)
    for i, h in enumerate(hs):
        ax = np.atleast_1d(axes)[i]
        for c, label in enumerate(labels):
            ys = [b.get(label, 0.0) for p in shown for b in p["belief"][h]]
            ax.plot(np.arange(1, len(ys) + 1), ys, color=_colour(label, c), label=label)
        for k, pres in enumerate(shown):
            c = labels.index(pres["label"])
            colour = _colour(pres["label"], c)
            ax.axvspan(k * L + 0.5, (k + 1) * L + 0.5, color=colour, alpha=0.08)
            if k:
                ax.axvline(k * L + 0.5, color="k", ls="--", lw=0.8)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(f"belief, SMC{h}")
    axes_list = np.atleast_1d(axes)
    axes_list[0].legend(loc="upper right", fontsize=8, ncol=len(labels))
    axes_list[-1].set_xlabel(
        "step of the test (dashed: the object is exchanged; shaded: presented)"
    )
    fig.suptitle(f"Fig. 5: belief per object, seed {f['seed']}")
    paths = [_save(fig, out / "fig5.png")]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for h, acc in sorted(f["accuracy_by_step"].items(), key=lambda x: int(x[0])):
        ax.plot(np.arange(1, len(acc) + 1), acc, marker="o", label=f"h={h}")
    ax.axhline(1.0 / max(1, len(labels)), color="k", ls=":", lw=0.8, label="chance")
    ax.set_xlabel("steps since the swap")
    ax.set_ylabel("presented object recognised")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    n = res["summary"][hs[0]]["presentations"] if hs else 0
    ax.set_title(f"Recognition after a swap ({n} presentations)")
    paths.append(_save(fig, out / "fig5_accuracy.png"))
    if all("latency" in res["summary"][h] for h in hs):  # results written before it: none
        paths.append(_fig5_survival(res, out))
    return paths


def _fig5_survival(res: Results, out: Path) -> Path:
    """Kaplan-Meier curves of "not yet recognised" per h, pooled over the seeds; the
    never-recognised are censored at the presentation's end (their count in the legend)."""
    plt = _pyplot()
    s = res["summary"]
    hs = sorted((k for k in s if k.isdigit()), key=int)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for h in hs:
        fit = s[h]["latency"]
        ts = [p[0] for p in fit["curve"]] + [fit["horizon"]]
        ys = [p[1] for p in fit["curve"]]
        ys.append(ys[-1])
        median = "not reached" if fit["median"] is None else f"{fit['median']:g}"
        label = f"h={h}: median {median}, {fit['censored']} of {fit['n']} censored"
        ax.step(ts, ys, where="post", label=label)
    ax.axhline(0.5, color="k", ls=":", lw=0.8)
    ax.set_xlabel("steps since the swap")
    ax.set_ylabel("not yet recognised (Kaplan-Meier)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title("Latency after a swap (never recognised: censored)")
    return _save(fig, out / "fig5_survival.png")


# -- fig6 -----------------------------------------------------------------------------------
def fig6(res: Results, out: Path) -> list[Path]:
    plt = _pyplot()
    f = res["figure"]
    labels = f["labels"]
    first = f["runs"][0]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for c, label in enumerate(labels):
        colour = _colour(label, c)
        ax.plot(first["window_ends"], first["longest"][label], color=colour, label=label)
        start = first["exploitation_start"].get(label)
        if start is not None:
            ax.axvline(start, color=colour, ls="--", lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("most rewards in a row per window")
    ax.set_title(
        f"Fig. 6: consecutive pushes of the current object (seed {first['seed']}; dashed: "
        "the class's exploitation starts)"
    )
    ax.legend()
    return [_save(fig, out / "fig6.png")]


# -- beyond ---------------------------------------------------------------------------------
def _rows(res: Results, study: str) -> list[dict[str, Any]]:
    keys = res["summary"]["studies"].get(study, [])
    by_key = {c["key"]: c for c in res["summary"]["conditions"]}
    return [by_key[k] for k in keys if k in by_key]


def _errbar(ax: Any, rows: Sequence[dict[str, Any]], x: Callable[[dict[str, Any]], float]) -> None:
    for strategy in sorted({r["strategy"] for r in rows}):
        mine = sorted((r for r in rows if r["strategy"] == strategy), key=x)
        xs = [x(r) for r in mine]
        ys = [r["accuracy"]["mean"] for r in mine]
        lo = [
            m - c[0] if c else 0.0
            for m, c in zip(ys, (r["accuracy"]["ci95"] for r in mine), strict=True)
        ]
        hi = [
            c[1] - m if c else 0.0
            for m, c in zip(ys, (r["accuracy"]["ci95"] for r in mine), strict=True)
        ]
        ax.errorbar(
            xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=strategy,
            color=STRATEGY_COLOURS.get(strategy),
        )  # fmt: skip


def beyond(res: Results, out: Path) -> list[Path]:
    plt = _pyplot()
    paths = []
    sorting = _rows(res, "sorting")
    if sorting:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        _errbar(axes[0], sorting, lambda r: r["classes"])
        axes[0].axhline(0.9, color="k", ls=":", lw=0.8)
        axes[0].text(2, 0.905, "conventional pipeline, 4 objects [11]", fontsize=7)
        axes[0].axhline(0.5, color="k", ls="--", lw=0.6)
        for ax in axes:
            ax.set_xticks(sorted({r["classes"] for r in sorting}))
        axes[0].set_xlabel("object classes")
        axes[0].set_ylabel("pushes to the correct side")
        axes[0].set_title("Sorting accuracy (mean, 95 % t interval)")
        axes[0].legend()
        for strategy in sorted({r["strategy"] for r in sorting}):
            mine = sorted(
                (r for r in sorting if r["strategy"] == strategy), key=lambda r: r["classes"]
            )
            xs = [r["classes"] for r in mine]
            ys = [r["mastery_step"]["mean"] for r in mine]
            axes[1].plot(
                xs, [np.nan if y is None else y for y in ys], marker="o", label=strategy,
                color=STRATEGY_COLOURS.get(strategy),
            )  # fmt: skip
            for xx, r in zip(xs, mine, strict=True):
                m = r["mastery_step"]
                if m["missing"]:
                    axes[1].annotate(
                        f"{m['missing']} of {m['n'] + m['missing']} never",
                        xy=(xx, 0.03), xycoords=("data", "axes fraction"), fontsize=7,
                        color=STRATEGY_COLOURS.get(strategy),
                    )  # fmt: skip
        axes[1].set_xlabel("object classes")
        axes[1].set_ylabel("steps to mastery")
        axes[1].set_title("Steps until 90 % of the last 50 pushes are correct")
        axes[1].legend()
        paths.append(_save(fig, out / "beyond_sorting.png"))
    jit, slip = _rows(res, "jitter"), _rows(res, "slip")
    if jit or slip:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        if jit:
            _errbar(axes[0], jit, lambda r: r["jitter_cm"])
        axes[0].set_xlabel("placement jitter (cm)")
        axes[0].set_ylabel("pushes to the correct side")
        axes[0].set_title("Robustness to placement")
        if slip:
            _errbar(axes[1], slip, lambda r: r["slip_scale"])
        axes[1].set_xlabel("slip (x the default spread and reversal loss)")
        axes[1].set_title("Robustness to slip")
        for ax in axes:
            ax.axhline(0.9, color="k", ls=":", lw=0.8)
            ax.legend()
        paths.append(_save(fig, out / "beyond_robustness.png"))
    rows = [r for r in res["summary"]["conditions"] if r["histories"][0] == 1]
    if rows:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        for ax, strategy in zip(axes, ("schema", "count"), strict=True):
            mine = [r for r in rows if r["strategy"] == strategy and r["jitter_cm"] == 1.5]
            mine = [r for r in mine if r["slip_scale"] == 1.0]
            for r in sorted(mine, key=lambda r: (r["classes"], len(r["histories"]))):
                hs = r["histories"]
                ys = [r["recognition"][str(h)]["mean"] for h in hs]
                ax.plot(
                    hs, [np.nan if y is None else y for y in ys], marker="o",
                    color=CLASS_COLOURS[(r["classes"] - 2) % 5],
                    ls="-" if len(hs) > 3 else "--", label=f"{r['classes']} classes, h<={max(hs)}",
                )  # fmt: skip
                ax.axhline(r["chance"], color=CLASS_COLOURS[(r["classes"] - 2) % 5], ls=":", lw=0.6)
            ax.set_xlabel("history length h")
            ax.set_title(f"Recognition after 10 steps ({strategy})")
            ax.legend(fontsize=7)
        axes[0].set_ylabel("presented object recognised")
        paths.append(_save(fig, out / "beyond_recognition.png"))
    return paths


def baselines(res: Results, out: Path) -> list[Path]:
    """Accuracy and steps to mastery per strategy, 2 and 4 classes (95 % t intervals)."""
    plt = _pyplot()
    rows = res["summary"]["conditions"]
    names = list(dict.fromkeys(r["strategy"] for r in rows))
    classes = sorted({r["classes"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.8 / max(1, len(classes))
    for j, k in enumerate(classes):
        mine = {r["strategy"]: r for r in rows if r["classes"] == k}
        xs = np.arange(len(names)) + (j - (len(classes) - 1) / 2) * width
        for ax, field, scale in ((axes[0], "accuracy", 100.0), (axes[1], "mastery_step", 1.0)):
            means, lows, highs = [], [], []
            for n in names:
                v = mine[n][field] if n in mine else {"mean": None}
                m = v.get("mean")
                ci = v.get("ci95") or [m, m]
                means.append(np.nan if m is None else m * scale)
                lows.append(0.0 if m is None else (m - ci[0]) * scale)
                highs.append(0.0 if m is None else (ci[1] - m) * scale)
            ax.bar(xs, means, width, yerr=[lows, highs], capsize=3, label=f"{k} classes",
                   color=CLASS_COLOURS[j % len(CLASS_COLOURS)])  # fmt: skip
            if field == "mastery_step":
                for x, n in zip(xs, names, strict=True):
                    v = mine[n][field] if n in mine else None
                    if v and v["missing"]:
                        ax.annotate(f"{v['missing']} never", xy=(x, 0), ha="center",
                                    va="bottom", fontsize=7, rotation=90)  # fmt: skip
    for ax in axes:
        ax.set_xticks(np.arange(len(names)), names, rotation=20)
        ax.legend(fontsize=8)
    axes[0].axhline(50, color="k", ls=":", lw=0.8)
    axes[0].set_ylim(0, 105)
    axes[0].set_ylabel("pushes to the correct side (%), last steps")
    axes[0].set_title("Sorting accuracy (mean over seeds, 95 % t interval)")
    axes[1].set_ylabel("steps")
    axes[1].set_title("Steps to mastery (90 % of the last 50 pushes)")
    return [_save(fig, out / "baselines.png")]


def twins(res: Results, out: Path) -> list[Path]:
    """Recognition in the twins world per classifier, among all four and within the pair."""
    plt = _pyplot()
    acc = res["summary"]["accuracy"]
    names = list(acc)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    chance = res["summary"]["chance"]
    for ax, which, title in ((axes[0], "all", "among the 4 objects"),
                             (axes[1], "pair", "against its twin")):  # fmt: skip
        for j, (mark, label) in enumerate((("score", f"step {res['settings']['score_step']}"),
                                           ("last", "last step"))):  # fmt: skip
            xs = np.arange(len(names)) + (j - 0.5) * 0.38
            vals = [acc[n][mark][which] for n in names]
            means = [100 * v["mean"] for v in vals]
            err = [[100 * (v["mean"] - v["ci95"][0]) for v in vals],
                   [100 * (v["ci95"][1] - v["mean"]) for v in vals]]  # fmt: skip
            ax.bar(xs, means, 0.38, yerr=err, capsize=3, label=label,
                   color=CLASS_COLOURS[j])  # fmt: skip
        ax.axhline(100 * chance[which], color="k", ls=":", lw=0.8)
        ax.set_xticks(np.arange(len(names)), [n.replace("_", "\n") for n in names])
        ax.set_title(f"Object named {title}")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("presentations (%), mean over seeds, 95 % t interval")
    return [_save(fig, out / "twins.png")]


def recognition(res: Results, out: Path) -> list[Path]:
    """Survival of non-recognition per evidence (window 10), and per integration (SMC h=1)."""
    plt = _pyplot()
    surv = res["figure"]["survival"]
    steps = np.arange(1, res["figure"]["steps"] + 1)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    evidence = list(dict.fromkeys(m.split(":")[0] for m in surv))
    for j, e in enumerate(evidence):
        axes[0].step(steps, surv[f"{e}:w10"], where="post", label=e,
                     color=CLASS_COLOURS[j % len(CLASS_COLOURS)] if j < 5 else "k",
                     linestyle="--" if e.startswith("belief") else "-")  # fmt: skip
    integrations = [m.split(":")[1] for m in surv if m.startswith("smc1:")]
    for j, i in enumerate(integrations):
        axes[1].step(steps, surv[f"smc1:{i}"], where="post", label=i,
                     color=CLASS_COLOURS[j % len(CLASS_COLOURS)])  # fmt: skip
    axes[0].set_title("Not yet recognised (window 10)")
    axes[1].set_title("Not yet recognised (SMC h=1, per integration)")
    for ax in axes:
        ax.set_xlabel("steps after the swap")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("share of presentations (misses never leave)")
    return [_save(fig, out / "recognition.png")]


def nullmodel(res: Results, out: Path) -> list[Path]:
    """Fig. 3c's share with the true labels and under block-permuted labels, per h."""
    plt = _pyplot()
    shares = res["figure"]["shares"]
    hs = [int(h) for h in shares]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for key, colour, label in (("real", "tab:red", "true labels"),
                               ("null", "tab:gray", "block-permuted labels")):  # fmt: skip
        m = [100 * shares[str(h)][key]["mean"] for h in hs]
        ci = [shares[str(h)][key]["ci95"] for h in hs]
        axes[0].errorbar(hs, m, yerr=[[v - 100 * c[0] for v, c in zip(m, ci, strict=True)],
                                      [100 * c[1] - v for v, c in zip(m, ci, strict=True)]],
                         marker="o", capsize=3, color=colour, label=label)  # fmt: skip
    ex = [shares[str(h)]["excess"] for h in hs]
    axes[1].errorbar(hs, [100 * e["mean"] for e in ex],
                     yerr=[[100 * (e["mean"] - e["ci95"][0]) for e in ex],
                           [100 * (e["ci95"][1] - e["mean"]) for e in ex]],
                     marker="o", capsize=3, color="k")  # fmt: skip
    axes[1].axhline(0, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel("object-specific SMCs (%)")
    axes[0].set_title("Fig. 3c and its null (mean, 95 % t interval)")
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel("true - null (percentage points)")
    axes[1].set_title("Excess over the null")
    for ax in axes:
        ax.set_xlabel("history length h")
    return [_save(fig, out / "nullmodel.png")]


def prediction(res: Results, out: Path) -> list[Path]:
    """Held-out log-loss per predictor, under the schema and under random actions."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    names = list(res["figure"])
    keys = list(res["figure"][names[0]])
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        bits = res["figure"][name]
        xs = np.arange(len(keys)) + (j - (len(names) - 1) / 2) * width
        means = [bits[k]["mean"] for k in keys]
        err = [[bits[k]["mean"] - bits[k]["ci95"][0] for k in keys],
               [bits[k]["ci95"][1] - bits[k]["mean"] for k in keys]]  # fmt: skip
        ax.bar(xs, means, width, yerr=err, capsize=3, label=name, color=CLASS_COLOURS[j])
    ax.axhline(math.log2(5), color="k", ls=":", lw=0.8)
    ax.set_xticks(np.arange(len(keys)), keys)
    ax.set_ylabel("held-out log-loss (bits per step)")
    ax.set_title("Predicting s(t+1) (mean over seeds, 95 % t interval; dotted: log2 5)")
    ax.legend(fontsize=8)
    return [_save(fig, out / "prediction.png")]


def _ratio_panel(
    ax: Any, names: Sequence[str], series: Sequence[tuple[str, Sequence[dict[str, Any]]]]
) -> None:
    """Per name a point with its 95 % interval for each (label, ratios) of ``series``."""
    ys = np.arange(len(names))[::-1]
    for j, (label, ratios) in enumerate(series):
        shift = (j - (len(series) - 1) / 2) * 0.25
        for y, r in zip(ys, ratios, strict=True):
            if r.get("mean") is None:
                continue
            ci = r.get("ci95") or [r["mean"], r["mean"]]
            ax.errorbar(
                r["mean"], y + shift, xerr=[[r["mean"] - ci[0]], [ci[1] - r["mean"]]],
                marker="os"[j % 2], capsize=3, color=CLASS_COLOURS[j],
                label=label if y == ys[0] else None,
            )  # fmt: skip
    ax.axvline(11_000 / 3_000, color="k", ls=":", lw=0.8)
    ax.axvline(1.0, color="k", ls="--", lw=0.6)
    ax.set_yticks(ys, list(names), fontsize=7)
    ax.set_xlabel("can / box, steps with it in front until exploiting")
    if len(series) > 1:
        ax.legend(fontsize=7, loc="lower right")


def sensitivity(res: Results, out: Path) -> list[Path]:
    """The can/box ratio per criterion (default world) and per world cell (Fig. 6's
    criterion and the strictest run criterion), with 95 % t intervals over seeds; dotted: the
    paper's 11,000 / 3,000."""
    plt = _pyplot()
    s, settings = res["summary"], res["settings"]
    cells = s["cells"]
    default = next((c for c in cells if c["cell"] == "default"), cells[0])
    rows = max(len(s["criteria"]), len(cells))
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.8 + 0.28 * rows))
    keys = list(default["criteria"])
    _ratio_panel(axes[0], keys, [("ratio", [default["criteria"][k]["ratio"] for k in keys])])
    where = "the world of Fig. 6" if default["cell"] == "default" else default["cell"]
    axes[0].set_title(f"criteria, {where}", fontsize=9)
    chosen = [s["primary"]]
    if settings.get("run_lengths") and settings.get("run_medians"):
        runs = f"runs{max(settings['run_lengths'])}@{max(settings['run_medians'])}"
        chosen += [runs] if runs in default["criteria"] else []
    names = [c["cell"].replace("+", "+\n") for c in cells]
    _ratio_panel(axes[1], names, [(k, [c["criteria"][k]["ratio"] for c in cells]) for k in chosen])
    axes[1].set_title("world cells (one parameter at a time)", fontsize=9)
    fig.tight_layout()
    return [_save(fig, out / "sensitivity.png")]


def active(res: Results, out: Path) -> list[Path]:
    """Kaplan-Meier curves of recognition after a swap per strategy + belief, per world."""
    plt = _pyplot()
    curves = res["figure"]
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
    for ax, (world, arms) in zip(axes[0], curves.items(), strict=True):
        for j, (arm, curve) in enumerate(arms.items()):
            xs = [p[0] for p in curve]
            ys = [p[1] for p in curve]
            ax.step(xs, ys, where="post", label=arm, color=CLASS_COLOURS[j % len(CLASS_COLOURS)])
        ax.axhline(0.5, color="k", ls=":", lw=0.8)
        ax.set_title(f"{world}: not yet recognised after a swap")
        ax.set_xlabel("steps after the swap")
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("Kaplan-Meier S(t), all seeds")
    return [_save(fig, out / "active.png")]


def planning(res: Results, out: Path) -> list[Path]:
    """Accuracy per strategy (95 % t interval) and the Kaplan-Meier curves of mastery."""
    plt = _pyplot()
    rows = res["summary"]["conditions"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    names = [r["strategy"] for r in rows]
    means = [100 * (r["accuracy"]["mean"] or 0.0) for r in rows]
    cis = [r["accuracy"]["ci95"] or [r["accuracy"]["mean"]] * 2 for r in rows]
    err = [[m - 100 * c[0] for m, c in zip(means, cis, strict=True)],
           [100 * c[1] - m for m, c in zip(means, cis, strict=True)]]  # fmt: skip
    axes[0].bar(np.arange(len(names)), means, yerr=err, capsize=3, color=CLASS_COLOURS[0])
    axes[0].set_xticks(np.arange(len(names)), names, rotation=15)
    axes[0].axhline(50, color="k", ls=":", lw=0.8)
    axes[0].set_ylim(0, 105)
    axes[0].set_ylabel("pushes to the correct side (%), last steps")
    for j, r in enumerate(rows):
        curve = r["mastery"]["curve"]
        axes[1].step([p[0] for p in curve], [p[1] for p in curve], where="post",
                     label=f"{r['strategy']} ({r['mastery']['censored']} censored)",
                     color=_colour(r["strategy"], j))  # fmt: skip
    axes[1].set_xlabel("steps")
    axes[1].set_ylabel("share of seeds not yet mastered")
    axes[1].set_title("Steps to mastery (Kaplan-Meier over seeds)")
    axes[1].legend(fontsize=8)
    return [_save(fig, out / "planning.png")]


def history(res: Results, out: Path) -> list[Path]:
    """Log-loss of the mixture and the best of each smoothing, and recognition per h, against
    the training length."""
    plt = _pyplot()
    rows = res["summary"]["checkpoints"]
    steps = [r["steps"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    hs = res["settings"]["histories"]
    for j, fam in enumerate(("kt", "add01_", "chain")):
        for h in hs:
            key = f"{fam}{h}"
            axes[0].plot(steps, [r["bits"][key]["mean"] for r in rows], marker=".", lw=0.8,
                         color=CLASS_COLOURS[j % len(CLASS_COLOURS)], alpha=0.3 + 0.7 * h / max(hs),
                         label=key if h in (hs[0], hs[-1]) else None)  # fmt: skip
    axes[0].plot(steps, [r["bits"]["mixture"]["mean"] for r in rows], "k-o", label="mixture")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("training steps")
    axes[0].set_ylabel("held-out log-loss (bits per step)")
    axes[0].legend(fontsize=7, ncol=2)
    keys = list(rows[-1]["recognition"])
    for j, key in enumerate(keys):
        axes[1].plot(steps, [100 * r["recognition"][key]["mean"] if key in r["recognition"]
                             else np.nan for r in rows], marker="o", label=key,
                     color=f"C{j}")  # fmt: skip
    axes[1].set_xscale("log")
    axes[1].set_xlabel("training steps")
    axes[1].set_ylabel("object named, window 10 (%)")
    axes[1].legend(fontsize=7)
    return [_save(fig, out / "history.png")]


DRAWERS: dict[str, Callable[[Results, Path], list[Path]]] = {
    "fig3": fig3,
    "fig4": fig4,
    "fig5": fig5,
    "fig6": fig6,
    "beyond": beyond,
    "baselines": baselines,
    "recognition": recognition,
    "twins": twins,
    "nullmodel": nullmodel,
    "prediction": prediction,
    "sensitivity": sensitivity,
    "active": active,
    "planning": planning,
    "history": history,
}


def draw(results: Results, out: Path) -> list[Path]:
    """Draw the figures of ``results`` into folder ``out``; the PNG paths."""
    name = results["experiment"]
    try:
        drawer = DRAWERS[name]
    except KeyError:
        raise ValueError(f"no figures for experiment {name!r}; known: {sorted(DRAWERS)}") from None
    _pyplot()
    out.mkdir(parents=True, exist_ok=True)
    return drawer(results, out)
