"""The PNGs of a run, from its :class:`~rain_twin.analysis.reader.Log` (``rain-twin replay``).

Every time plot spans the run's own duration (:func:`run_duration`), whatever topic
stopped early, so their axes agree; the trajectory's legend sits outside the arena.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rain_twin.analysis.intervals import state_at
from rain_twin.analysis.metrics import chassis_corners, localization_errors, rect_corners
from rain_twin.analysis.reader import Log, arena_walls, scenario_goals, scenario_obstacles, scenario_starts
from rain_twin.analysis.rx import matrix_from_log
from rain_twin.core import units
from rain_twin.core.protocol import MsgType
from rain_twin.runlog.writer import RESERVED_RADIUS_M, STATE_RGBA, reserved_disc_world, state_name


def _rgb(state: str) -> tuple[float, float, float]:
    return STATE_RGBA.get(state, STATE_RGBA["UNKNOWN"])[:3]


def plots(log: Log, out_dir: Path | str, disc_every_s: float | None = None) -> list[Path]:
    """Write the run's PNGs into ``out_dir``; returns the files written.

    trajectory.png (arena, obstacles named above them, starts, goals as green X, paths,
    reserved discs and chassis at intervals coloured by state; the legend to the right of
    the arena), states.png, ir.png, wheels.png, localization_error.png, rx_matrix.png (the drop
    matrix, analysis/rx.py, with two robots or more) -- each only when the
    log has the data for it, the time plots all from 0 to the run's duration (``Log.duration_s``).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Patch, Polygon, Rectangle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    ids = log.robot_ids
    colours = plt.get_cmap("tab10")
    goals = scenario_goals(log.scenario)
    starts = scenario_starts(log.scenario)

    t_end = log.duration_s

    def time_axis(ax: Any) -> None:
        """The run's own time axis, whatever topic stopped early (wheels stop with the motors)."""
        ax.set_xlim(0.0, max(t_end, 1e-3))

    def save(fig: Any, name: str) -> None:
        p = out / name
        fig.savefig(p, dpi=110, bbox_inches="tight")      # "tight": the legend outside stays in
        plt.close(fig)
        written.append(p)

    # trajectory over the arena
    fig, ax = plt.subplots(figsize=(10.5, 7))
    ax.add_patch(Rectangle((-units.FLOOR_W_CM / 200, -units.FLOOR_H_CM / 200), units.FLOOR_W_CM / 100,
                           units.FLOOR_H_CM / 100, fill=False, ls=":", ec="0.5", label="camera view"))
    for cx, cy, sx, sy in arena_walls(str(log.scenario.get("arena", "lab"))):
        ax.add_patch(Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, color="0.55"))
    for ob in scenario_obstacles(log.scenario):
        ax.add_patch(Polygon(rect_corners(ob["cx"], ob["cy"], ob["size_x"], ob["size_y"], ob["yaw"]),
                             closed=True, color=(0.55, 0.3, 0.2)))
        top = float(rect_corners(ob["cx"], ob["cy"], ob["size_x"], ob["size_y"], ob["yaw"])[:, 1].max())
        ax.annotate(ob["name"], (ob["cx"], top), textcoords="offset points", xytext=(0, 3), ha="center",
                    va="bottom", fontsize=7, color="0.1", zorder=5,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
    span = max((p.t[-1] - p.t[0] for p in log.poses.values() if len(p)), default=0.0)
    every = disc_every_s or max(span / 8.0, 0.5)
    for k, rid in enumerate(ids):
        c = colours(k % 10)
        track = log.poses.get(rid)
        if track is not None and len(track):
            ax.plot(track.x, track.y, "-", color=c, lw=1.6, label=f"rain{rid} path")
            times = np.arange(track.t[0], track.t[-1] + 1e-9, every)
            x, y, th = track.at(times)
            for _ti, xi, yi, thi, st in zip(times, x, y, th, state_at(log.states(rid), times)):
                cx, cy = reserved_disc_world(xi, yi, thi)
                ax.add_patch(Circle((cx, cy), RESERVED_RADIUS_M, fill=False, ec=_rgb(st), lw=1.0, alpha=0.9))
                ax.add_patch(Polygon(chassis_corners(xi, yi, thi), closed=True, fill=False, ec=c, lw=0.8))
        s = starts.get(rid) or ((track.x[0], track.y[0], track.theta[0]) if track is not None and len(track) else None)
        if s is not None:
            ax.plot(s[0], s[1], "o", mfc="none", mec=c, ms=9, mew=2)
            ax.annotate(f"start {rid}", (s[0], s[1]), textcoords="offset points", xytext=(6, 6), fontsize=8)
        if rid in goals:
            gx, gy = goals[rid]
            ax.plot(gx, gy, "X", color=(0.0, 0.75, 0.0), ms=14, mec="k", mew=0.8)
            ax.add_patch(Circle((gx, gy), log.goal_threshold_m, fill=False, ls="--", ec=(0.0, 0.6, 0.0)))
            ax.annotate(f"goal {rid}", (gx, gy), textcoords="offset points", xytext=(11, -14), fontsize=8)
        locs = log.localizations(rid)
        recv = [(r["sx"], r["sy"]) for r in locs.rows
                if r.get("received", True) and int(r.get("id", rid)) == rid and int(r.get("mt", 1)) == MsgType.STATUS]
        if recv:
            w = np.array([units.px_to_world(u, v) for u, v in recv])
            ax.plot(w[:, 0], w[:, 1], ".", color=c, ms=2.5, alpha=0.6)
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(fc="none", ec=_rgb(s), label=f"disc: {s.lower().replace('_', ' ')}")
                for s in ("HOLD", "STRAIGHT", "ROLL", "ROLL2", "GOAL_REACHED", "HALT")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    ax.set_aspect("equal")
    walls = arena_walls(str(log.scenario.get("arena", "lab")))
    if walls:
        ax.set_xlim(-1.0, 1.0)
        ax.set_ylim(-0.76, 0.76)
    else:
        ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    title = log.scenario.get("name", log.path.stem)
    ax.set_title(f"{title}: trajectories{' (truncated log)' if log.truncated else ''}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save(fig, "trajectory.png")

    with_states = [rid for rid in ids if len(log.states(rid))]
    if with_states:
        fig, ax = plt.subplots(figsize=(10, 0.7 * len(with_states) + 1.4))
        seen: set[str] = set()
        for row, rid in enumerate(with_states):
            s = log.states(rid)
            t = np.append(s.t, max(t_end, s.t[-1]))
            for i, r in enumerate(s.rows):
                st = state_name(r.get("state"))
                seen.add(st)
                ax.broken_barh([(t[i], t[i + 1] - t[i])], (row - 0.4, 0.8), color=_rgb(st))
        ax.set_yticks(range(len(with_states)), [f"rain{r}" for r in with_states])
        time_axis(ax)
        ax.set_xlabel("simulated time (s)")
        ax.set_title("COAC state", loc="left")
        ax.legend(handles=[Patch(color=_rgb(s), label=s.lower()) for s in STATE_RGBA if s in seen],
                  loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=6, fontsize=8, frameon=False)
        ax.set_ylim(-0.6, len(with_states) - 0.4)
        fig.tight_layout()
        save(fig, "states.png")

    def per_robot_panels(robot_ids: list[int], row_height: float, title: str, name: str, draw) -> None:
        """One panel per robot, stacked on a shared time axis; ``draw(ax, rid)`` fills one."""
        if not robot_ids:
            return
        fig, axes = plt.subplots(len(robot_ids), 1, figsize=(10, row_height * len(robot_ids)), sharex=True,
                                 squeeze=False)
        for ax, rid in zip(axes[:, 0], robot_ids):
            draw(ax, rid)
            ax.grid(alpha=0.3)
        time_axis(axes[-1, 0])                       # shared: every panel
        axes[-1, 0].set_xlabel("simulated time (s)")
        axes[0, 0].set_title(title)
        fig.tight_layout()
        save(fig, name)

    def draw_ir(ax, rid: int) -> None:
        t, b = log.ir(rid)
        for i in range(5):
            ax.step(t, b[:, i], where="post", label=f"S{i + 1}")
        ax.set_ylim(-5, 260)
        ax.set_ylabel(f"rain{rid} IR byte")
        ax.legend(loc="lower left", ncol=5, fontsize=7)

    def draw_wheels(ax, rid: int) -> None:
        w = log.wheels(rid)
        for side, c in (("dx", "tab:red"), ("sx", "tab:blue")):
            ax.step(w.t, w.column(f"ref_{side}"), where="post", color=c, ls="--", label=f"ref {side.upper()}")
            ax.plot(w.t, w.column(f"ticks_{side}"), ".-", color=c, ms=3, lw=1, label=f"measured {side.upper()}")
        ax.set_ylabel(f"rain{rid} ticks / 100 ms")
        ax.legend(loc="lower right", ncol=4, fontsize=7)

    per_robot_panels([rid for rid in ids if len(log.robot_series(rid, "ir"))], 2.6,
                     "PSoC_APF IR bytes (255 = nothing within 50 cm)", "ir.png", draw_ir)
    per_robot_panels([rid for rid in ids if len(log.wheels(rid))], 2.8,
                     "PSoC_MOTOR: speed reference vs measured (DX right, SX left)", "wheels.png", draw_wheels)

    errs = {rid: localization_errors(log, rid) for rid in ids}
    errs = {rid: e for rid, e in errs.items() if len(e[0])}
    if errs:
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
        for _k, (rid, (t, dp, dth, rec)) in enumerate(errs.items()):
            c = colours(ids.index(rid) % 10)
            a1.plot(t[rec], 100 * dp[rec], ".", color=c, ms=3, label=f"rain{rid} received")
            a2.plot(t[rec], np.degrees(dth[rec]), ".", color=c, ms=3)
            if (~rec).any():
                a1.plot(t[~rec], 100 * dp[~rec], "x", color=c, ms=4, label=f"rain{rid} dropped")
        a1.set_ylabel("position error (cm)")
        a2.set_ylabel("heading error (deg)")
        a2.set_xlabel("simulated time (s)")
        time_axis(a2)
        a1.set_title("localisation datagrams vs true pose")
        a1.legend(fontsize=7, ncol=4)
        a1.grid(alpha=0.3)
        a2.grid(alpha=0.3)
        fig.tight_layout()
        save(fig, "localization_error.png")

    matrix = matrix_from_log(log)
    senders = sorted({int(s) for row in matrix.values() for s in row})
    receivers = sorted(int(r) for r in matrix)
    if len(receivers) > 1 and senders:
        lost = np.full((len(receivers), len(senders)), np.nan)
        gap = np.full_like(lost, np.nan)
        for i, r in enumerate(receivers):
            for j, snd in enumerate(senders):
                c = matrix[str(r)].get(str(snd))
                if c is not None and c["sent"]:
                    lost[i, j] = 1.0 - c["received"] / c["sent"]
                    gap[i, j] = c["longest_gap_s"]
        fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(senders), 1.0 + 0.7 * len(receivers)))
        im = ax.imshow(lost, cmap="Reds", vmin=0.0, vmax=1.0)
        for i in range(len(receivers)):
            for j in range(len(senders)):
                if lost[i, j] == lost[i, j]:
                    ax.text(j, i, f"{100 * lost[i, j]:.0f}%\n{gap[i, j]:.2f} s", ha="center", va="center",
                            fontsize=7, color="white" if lost[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(senders)), [f"rain{s}" for s in senders])
        ax.set_yticks(range(len(receivers)), [f"rain{r}" for r in receivers])
        ax.set_xlabel("sender (whose status datagram)")
        ax.set_ylabel("receiver (whose TMote)")
        ax.set_title("status datagrams lost, and the longest time without one", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="fraction lost")
        fig.tight_layout()
        save(fig, "rx_matrix.png")
    return written
