#!/usr/bin/env python3
"""Writes scenarios/moving/*.json: the paper's intersection (its roads, trees, ego and
horizon) with moving road users instead of the standing ones (issue #22): a pedestrian
crossing into the ego's path, a car following the ego, and an oncoming car turning
across it. Deterministic; rerun after editing."""
import json, math, os, sys

here = os.path.dirname(os.path.abspath(__file__))
root = os.path.normpath(os.path.join(here, "..", ".."))

def load(n):
    with open(os.path.join(root, "scenarios", f"paper-case-{n}.json")) as f:
        return json.load(f)

def rect(cx, cy, l, w, heading):
    return {"type": "rect", "center": [cx, cy], "size": [l, w], "heading": heading}

def straight(x, y, phi, v, t_end=2.5, dt=0.1):
    return [{"t": round(k * dt, 6), "x": x + v * math.cos(phi) * k * dt,
             "y": y + v * math.sin(phi) * k * dt, "phi": phi, "v": v}
            for k in range(int(round(t_end / dt)) + 1)]

def turning(x, y, v, x_turn, radius, t_start=0.0, t_end=2.5, dt=0.1):
    """Heading +x at speed v from (x, y), a left turn of `radius` starting at x_turn,
    then +y; the recording starts `t_start` s into that motion."""
    out, s_turn, arc = [], x_turn - x, 0.5 * math.pi * radius
    for k in range(int(round(t_end / dt)) + 1):
        s = v * (k * dt + t_start)
        if s <= s_turn:
            px, py, phi = x + s, y, 0.0
        elif s <= s_turn + arc:
            a = (s - s_turn) / radius
            px, py, phi = x_turn + radius * math.sin(a), y + radius * (1 - math.cos(a)), a
        else:
            d = s - s_turn - arc
            px, py, phi = x_turn + radius, y + radius + d, 0.5 * math.pi
        out.append({"t": round(k * dt, 6), "x": px, "y": py, "phi": phi, "v": v})
    return out

def scene(n, name, description, objects):
    s = load(n)
    s["name"] = name
    s["description"] = description
    # the intersection's trees stay; the standing road users give way to moving ones
    s["objects"] = [o for o in s["objects"] if o["class"] == "tree"] + objects
    with open(os.path.join(root, "scenarios", "moving", f"{name}.json"), "w") as f:
        json.dump(s, f, indent=1)
        f.write("\n")

# A pedestrian runs (3 m/s) across the ego's lane ahead of it.
scene(1, "moving-pedestrian-crossing",
      "The paper's intersection with a pedestrian crossing into the ego's path: from (0, 13) at 3 m/s "
      "towards +y, on the ego's line y = 17 at t = 1.33 s, when a constant-speed ego is there.",
      [{"class": "pedestrian", "shape": {"type": "circle", "center": [0.0, 13.0], "radius": 0.5},
        "velocity": [0.0, 3.0], "trajectory": straight(0.0, 13.0, 0.5 * math.pi, 3.0)}])

# A car follows the ego at its speed, 1.9 m behind its rear bumper.
scene(2, "moving-follower",
      "The paper's intersection with a car following the ego at 20 m/s, 1.9 m behind its rear bumper: "
      "keeping speed is collision-free, braking hard is not.",
      [{"class": "car", "shape": rect(32.0, 17.0, 4.5, 1.8, math.pi),
        "velocity": [-20.0, 0.0], "trajectory": straight(32.0, 17.0, math.pi, 20.0)}])

# An oncoming car (5 m/s) already in its left turn across the ego's path.
turn = turning(-12.0, 14.5, 5.0, -5.0, 6.0, t_start=1.76)
p0 = turn[0]
scene(3, "moving-oncoming-turn",
      "The paper's intersection with an oncoming car at 5 m/s in a left turn (radius 6 m) "
      "across the ego's path into the vertical road: it is on the ego's line at x = 1 when a "
      "constant-speed ego gets there (t = 1.3 s); braking stops short of it.",
      [{"class": "car", "shape": rect(p0["x"], p0["y"], 4.5, 1.8, p0["phi"]),
        "velocity": [5.0 * math.cos(p0["phi"]), 5.0 * math.sin(p0["phi"])], "trajectory": turn}])
