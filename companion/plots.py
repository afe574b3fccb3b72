"""PNG plots of a flight: trajectory (3-D and top view, coloured by slot, feasible slots
marked), power split per slot, per-user rates against R_min.

Slots are numbered 1 .. L on every axis, as on the console (``slot 1/60``); the records
themselves count from 0 (``slot_number`` converts). Legends sit outside the data.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

CMAP = "viridis"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: Path) -> None:
    """PNG (``path`` may be a temporary name without the extension); the figure is closed
    also when the write fails."""
    try:
        fig.savefig(path, dpi=110, format="png")
    finally:
        plt.close(fig)


def slot_number(record: dict[str, Any]) -> int:
    """The 1-based slot number of a slot record, as the console's progress lines print it."""
    return int(record["slot"]) + 1


def _feasible(slots: list[dict[str, Any]]) -> np.ndarray:
    """[L] 1 feasible, 0 infeasible, -1 not scored."""
    return np.array([-1 if r.get("feasible") is None else int(bool(r["feasible"])) for r in slots])


def plot_trajectory(path: Path, track_m: np.ndarray, slots: list[dict[str, Any]] | None = None,
                    users_first_m: np.ndarray | None = None, users_last_m: np.ndarray | None = None,
                    title: str = "UAV trajectory") -> Path:
    """track_m [T, 3] ENU from telemetry (grey: the whole flight, take-off and landing
    included); slot starts from the slot records, joined in time order and coloured by
    slot number; filled circles where the slot met every constraint, crosses where not."""
    plt = _plt()
    from matplotlib import colors

    slots = slots or []
    fig = plt.figure(figsize=(12.5, 6.0))
    grid = fig.add_gridspec(1, 2, width_ratios=(1.15, 1.0))
    ax = fig.add_subplot(grid[0], projection="3d")
    top = fig.add_subplot(grid[1])
    pos = np.array([[r["x_m"], r["y_m"], r["z_m"]] for r in slots], float).reshape(-1, 3)
    num = np.array([slot_number(r) for r in slots])
    feas = _feasible(slots)
    norm = colors.Normalize(vmin=1, vmax=max(int(num.max()) if num.size else 1, 2))
    cmap = plt.get_cmap(CMAP)
    if track_m.size:
        ax.plot(track_m[:, 0], track_m[:, 1], track_m[:, 2], lw=0.8, color="0.6")
        top.plot(track_m[:, 0], track_m[:, 1], lw=0.8, color="0.6")
    for i in range(len(pos) - 1):  # the path slot by slot, coloured by time
        c = cmap(norm(num[i]))
        ax.plot(*pos[i:i + 2].T, color=c, lw=1.8)
        top.plot(pos[i:i + 2, 0], pos[i:i + 2, 1], color=c, lw=1.8)
    for sel, marker in ((feas == 1, "o"), (feas == 0, "X"), (feas == -1, ".")):
        if sel.any():
            kw = {"c": num[sel], "cmap": CMAP, "norm": norm, "marker": marker, "s": 36 if marker != "." else 20,
                  "edgecolors": "k" if marker == "o" else "none", "linewidths": 0.4}
            ax.scatter(pos[sel, 0], pos[sel, 1], pos[sel, 2], depthshade=False, **kw)
            top.scatter(pos[sel, 0], pos[sel, 1], **kw)
    for u, marker, color in ((users_first_m, "^", "tab:orange"), (users_last_m, "v", "tab:red")):
        if u is not None:
            ax.scatter(u[:, 0], u[:, 1], u[:, 2], marker=marker, color=color, s=40, depthshade=False)
            top.scatter(u[:, 0], u[:, 1], marker=marker, color=color, s=40)
    ax.scatter([0], [0], [0], marker="*", s=180, color="k", depthshade=False)
    top.scatter([0], [0], marker="*", s=180, color="k")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("up [m]")
    ax.set_title("3-D")
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_title("seen from above")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    if num.size:
        sm = plt.cm.ScalarMappable(norm=norm, cmap=CMAP)
        cb = fig.colorbar(sm, ax=top, fraction=0.05, pad=0.02)
        cb.set_label("slot (1 = first)")
    n_ok, n_scored = int((feas == 1).sum()), int((feas >= 0).sum())
    sub = f": {n_ok} of {n_scored} slots feasible" if n_scored else ""
    fig.suptitle(f"{title}{sub}")
    # legend with neutral swatches (the markers themselves take their slot's colour)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="0.6", lw=0.8, label="telemetry track"),
               Line2D([], [], color=cmap(0.6), lw=1.8, label="slot to slot (colour: slot)")]
    for sel, marker, label in ((feas == 1, "o", "slot start, feasible"),
                               (feas == 0, "X", "slot start, infeasible"),
                               (feas == -1, ".", "slot start, not scored")):
        if sel.any():
            handles.append(Line2D([], [], ls="", marker=marker, color="0.45", markeredgecolor="k",
                                  markeredgewidth=0.4 if marker == "o" else 0, label=label))
    for u, marker, color, label in ((users_first_m, "^", "tab:orange", "users at the first slot"),
                                    (users_last_m, "v", "tab:red", "users at the last slot")):
        if u is not None:
            handles.append(Line2D([], [], ls="", marker=marker, color=color, label=label))
    handles.append(Line2D([], [], ls="", marker="*", markersize=12, color="k", label="home (take-off, landing)"))
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    _save(plt, fig, path)
    return path


def plot_power(path: Path, slots: list[dict[str, Any]]) -> Path:
    """Power per slot in three panels sharing the slot axis, each scaled to its own data
    (propulsion is ~150 W, the LEDs ~20 W, the circuit ~1 W: on one axis from 0 the LED
    and circuit variation would be invisible): total and propulsion, LEDs, circuit."""
    plt = _plt()
    s = np.array([slot_number(r) for r in slots])

    def col(k: str) -> np.ndarray:
        return np.array([r.get(k) if r.get(k) is not None else np.nan for r in slots], float)

    prop, led, cir, tot = col("p_prop_w"), col("p_led_w"), col("p_cir_w"), col("p_tot_w")
    fig, (ax, bx, cx) = plt.subplots(3, 1, figsize=(9, 6.2), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 2, 1.2]})
    ax.plot(s, tot, color="k", lw=1.4, marker=".", label="total P_tot")
    ax.plot(s, prop, color="tab:blue", lw=1.2, label="propulsion")
    infeasible = _feasible(slots) == 0
    if infeasible.any():
        ax.scatter(s[infeasible], tot[infeasible], marker="x", color="tab:red", zorder=3,
                   label="slot infeasible")
    ax.set_ylabel("power [W]")
    ax.set_title("Power per slot")
    bx.step(s, led, where="mid", color="tab:orange", lw=1.4, label="LEDs")
    bx.set_ylabel("LEDs [W]")
    cx.step(s, cir, where="mid", color="tab:green", lw=1.4, label="circuit")
    cx.set_ylabel("circuit [W]")
    cx.set_xlabel("slot (1 = first)")
    if np.isfinite(cir).any() and np.nanmax(cir) - np.nanmin(cir) < 0.2:
        mid = float(np.nanmean(cir))  # a flat line: show it inside a readable +-0.5 W window
        cx.set_ylim(mid - 0.5, mid + 0.5)
    for a in (ax, bx, cx):
        a.grid(True, alpha=0.3)
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    _save(plt, fig, path)
    return path


def plot_rates(path: Path, slots: list[dict[str, Any]], r_min: float | None) -> Path:
    plt = _plt()
    rows = [r for r in slots if r.get("rates_bit_s_hz")]
    fig, ax = plt.subplots(figsize=(9, 4))
    if rows:
        s = np.array([slot_number(r) for r in rows])
        rates = np.array([r["rates_bit_s_hz"] for r in rows], float)
        for k in range(rates.shape[1]):
            ax.plot(s, rates[:, k], lw=1.0, label=f"user {k + 1}")
    if r_min is not None:
        ax.axhline(r_min, color="k", ls="--", lw=1.0, label="R_min")
    ax.set_xlabel("slot (1 = first)")
    ax.set_ylabel("rate [bit/s/Hz]")
    ax.set_title("Per-user rates")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    _save(plt, fig, path)
    return path


def plot_flight(out: Path, slots: list[dict[str, Any]], track_m: np.ndarray,
                r_min: float | None, failures: dict[str, str] | None = None) -> list[Path]:
    """All plots of a flight into ``out``; returns the files written (none, with one
    line of log, on the flight install, which has no matplotlib).

    Each file is written whole or not at all (:func:`companion.outputs.atomic_write`); one
    that fails (a full disk, a bug) is an entry ``{file: error}`` in ``failures`` (without
    it: one log line), and the next plot is still drawn."""
    from companion.outputs import FinalWrites, atomic_write

    files: list[Path] = []
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        log.warning("plots skipped: matplotlib is not installed (pip install 'uav-vlc[analysis]'); "
                    "`uav-vlc analyze DIR` draws them later from the logs")
        return files
    users = [r.get("user_pos_m") for r in slots if r.get("user_pos_m")]
    first = np.asarray(users[0], float).reshape(-1, 3) if users else None
    last = np.asarray(users[-1], float).reshape(-1, 3) if users else None
    draw: list[tuple[str, Any]] = [
        ("trajectory_3d.png", lambda p: plot_trajectory(p, track_m, slots, first, last))]
    if slots:
        draw += [("power.png", lambda p: plot_power(p, slots)),
                 ("rates.png", lambda p: plot_rates(p, slots, r_min))]
    final = FinalWrites()
    for name, fn in draw:
        written = final.run(name, functools.partial(atomic_write, out / name, b"", writer=fn))
        if written is not None:
            files.append(written)
    if failures is not None:
        failures.update(final.failures)  # the caller says them
    elif final.failures:
        from companion.outputs import reason

        log.error("plots not written: %s", "; ".join(f"{k} ({reason(text=v)})" for k, v in final.failures.items()))
    return files
