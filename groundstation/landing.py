"""The physical outcome of every failsafe in a session log, judged from the vehicle's true state (NC_VEHICLE_TRUTH),
not from the events that say a reaction happened: when the airframe's board left rate mode (land mode, or motors
off), how long the vehicle took to be and stay level (tilt below a bound), the worst tilt from 0.5 s on, the
vertical and horizontal speed at touchdown, how far it drifted, and the height at which the motors stopped
(never in the air: only on touchdown, the board's land detection, or after it).

`netcatch gs analyse` puts one row per failsafe into summary.json (`landings`); groundstation/failsafe_campaign.py
runs hundreds of injections and tabulates them (docs/reliability.md).
"""

from __future__ import annotations

import math
import typing

import numpy as np

LEVEL_TILT_DEG = 10.0     # the failsafe goal: tilt below this within LEVEL_WITHIN_S
LEVEL_WITHIN_S = 0.5
TOUCHDOWN_MAX_M_S = 1.0   # the failsafe goal: touchdown no faster than this, vertically
BOARD_RATE, BOARD_LAND, BOARD_MOTORS_OFF = 0, 1, 2  # vehicle_truth_t.board_mode (groundstation/vehicle.py)


def tilt_deg(q: typing.Sequence[float]) -> float:
    """Angle between the body z axis and the world's up, from a quaternion [w, x, y, z] body -> world."""
    _, x, y, _ = q
    n = sum(c * c for c in q)
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n))))


def landings(log: dict[str, list[tuple[int, typing.Any]]], injected: list[dict[str, typing.Any]] | None = None,
             half_xy_m: float = math.inf) -> list[dict[str, typing.Any]]:
    """One row per episode in which the board left rate mode in the air: its reason, the injection that caused it
    (if any, the latest one before it in the same episode), and the outcome. half_xy_m: the arena's half width;
    `left_arena` says whether the vehicle crossed a wall before touchdown (the model has no walls: in a lab it would
    have met the net or the wall there)."""
    truth = [m for _, m in log.get("NC_VEHICLE_TRUTH", [])]
    io = [m for _, m in log.get("NC_POLICY_IO", [])]
    rows = []
    for episode in sorted({m.episode for m in truth}):
        ep = [m for m in truth if m.episode == episode]
        start = next((k for k, m in enumerate(ep) if m.board_mode != BOARD_RATE and k > 0
                      and not ep[k - 1].pinned), None)
        if start is None:
            continue
        t0 = ep[start].utime
        cause = max((i for i in (injected or []) if i["episode"] == episode and i["utime"] <= t0),
                    key=lambda i: i["utime"], default=None)
        down = next((k for k in range(start, len(ep)) if ep[k].pinned), None)
        flight = ep[start:down + 1 if down is not None else len(ep)]
        tilts = np.array([tilt_deg(m.quaternion_wxyz) for m in flight])
        times = np.array([(m.utime - t0) * 1e-6 for m in flight])
        above = np.nonzero(tilts >= LEVEL_TILT_DEG)[0]
        level_s = 0.0 if len(above) == 0 else (float(times[above[-1] + 1]) if above[-1] + 1 < len(times) else None)
        late = tilts[times >= LEVEL_WITHIN_S]
        row: dict[str, typing.Any] = {
            "episode": episode, "reason": ep[start].board_reason, "mode": ep[start].board_mode,
            "fault": cause["fault"] if cause else None,
            "fault_to_land_mode_ms": round((t0 - cause["utime"]) * 1e-3, 1) if cause else None,
            "start_height_m": round(ep[start].position_m[2], 3), "start_tilt_deg": round(float(tilts[0]), 1),
            "start_speed_m_s": round(float(np.linalg.norm(ep[start].velocity_m_s)), 2),
            "level_after_s": None if level_s is None else round(level_s, 3),
            "max_tilt_after_0_5_s_deg": round(float(late.max()), 2) if len(late) else None,
        }
        if down is not None:
            hit = ep[down]
            row |= {"touchdown_after_s": round((hit.utime - t0) * 1e-6, 3),
                    "touchdown_vertical_m_s": round(-hit.velocity_m_s[2], 3),
                    "touchdown_horizontal_m_s": round(math.hypot(*hit.velocity_m_s[:2]), 3),
                    "drift_m": round(math.hypot(hit.position_m[0] - ep[start].position_m[0],
                                                hit.position_m[1] - ep[start].position_m[1]), 2),
                    "board_at_touchdown": ("rate", "land", "motors off")[ep[max(down - 1, start)].board_mode]}
        row["left_arena"] = any(max(abs(m.position_m[0]), abs(m.position_m[1])) > half_xy_m for m in flight)
        # Where the motors stopped: the first command with motors off after the start, or the board's own stop.
        off = next((m for m in io if m.utime >= t0 and not m.motors_enabled), None)
        airborne = [m for m in flight if not m.pinned]
        if off is not None:
            before = [m for m in airborne if m.utime <= off.utime]
            row["motors_off_in_air"] = bool(down is None or off.utime < ep[down].utime)
            row["motors_off_height_m"] = round(before[-1].position_m[2], 3) if before and row["motors_off_in_air"] \
                else 0.0
        else:
            row["motors_off_in_air"] = False
        row["ok"] = bool(level_s is not None and level_s <= LEVEL_WITHIN_S and not row["motors_off_in_air"]
                         and row.get("touchdown_vertical_m_s", math.inf) <= TOUCHDOWN_MAX_M_S)
        rows.append(row)
    return rows


def table(rows: list[dict[str, typing.Any]]) -> dict[str, typing.Any]:
    """Counts and worst cases over failsafe rows (per fault and over all)."""
    def summary(group: list[dict[str, typing.Any]]) -> dict[str, typing.Any]:
        td = [r["touchdown_vertical_m_s"] for r in group if "touchdown_vertical_m_s" in r]
        lv = [r["level_after_s"] for r in group if r["level_after_s"] is not None]
        late = [r["max_tilt_after_0_5_s_deg"] for r in group if r["max_tilt_after_0_5_s_deg"] is not None]
        return {"n": len(group), "ok": sum(r["ok"] for r in group),
                "level_within_0_5_s": sum(r["level_after_s"] is not None and r["level_after_s"] <= LEVEL_WITHIN_S
                                          for r in group),
                "level_after_s_max": max(lv) if lv else None,
                "max_tilt_after_0_5_s_deg": max(late) if late else None,
                "touched_down": len(td), "touchdown_vertical_m_s_max": max(td) if td else None,
                "touchdown_vertical_m_s_median": float(np.median(td)) if td else None,
                "floor_hits_above_1_m_s": sum(v > TOUCHDOWN_MAX_M_S for v in td),
                "motors_off_in_air": sum(r["motors_off_in_air"] for r in group),
                "drift_m_max": max((r["drift_m"] for r in group if "drift_m" in r), default=None),
                "left_arena": sum(r.get("left_arena", False) for r in group),
                "start_tilt_deg_max": max((r["start_tilt_deg"] for r in group), default=None)}

    faults = sorted({r["fault"] or r["reason"] for r in rows})
    return {"all": summary(rows), **{f: summary([r for r in rows if (r["fault"] or r["reason"]) == f])
                                     for f in faults}}
