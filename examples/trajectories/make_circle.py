"""Writes the circle example in its three forms: 0.8 m radius in 25 s about (0, 0.8) from the
origin, the heading turning at 0.15 rad/s.

- circle_linear.toml: waypoints every second, linear between them;
- circle_cubic.csv: the same waypoints as a CSV table, a cubic spline through them whose
  clamped ends take the circle's own velocity;
- circle_samples.toml + circle_100hz.csv: samples every 10 ms, headings wrapped to (-pi, pi]
  as a planner gives them, fitted within the default tolerance.

Run from anywhere: python examples/trajectories/make_circle.py
"""

import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
RADIUS_M = 0.8
PERIOD_S = 25.0
TURN_RAD_S = 0.15


def pose(t: float) -> tuple[float, float, float]:
    w = 2.0 * math.pi / PERIOD_S
    return RADIUS_M * math.sin(w * t), RADIUS_M * (1.0 - math.cos(w * t)), TURN_RAD_S * t


def main() -> None:
    way = [(float(t), *pose(t)) for t in range(26)]
    rows = ",\n".join(f"    [{t:g}, {x:.6f}, {y:.6f}, {p:.6f}]" for t, x, y, p in way)
    (HERE / "circle_linear.toml").write_text(
        "# Circle of 0.8 m radius in 25 s, heading turning at 0.15 rad/s: waypoints every second\n"
        f'[trajectory]\nname = "circle-linear"\ninterpolation = "linear"\nwaypoints = [\n{rows},\n]\n')
    w = 2.0 * math.pi / PERIOD_S
    speed = f"[{RADIUS_M * w:.6f}, 0.0, {TURN_RAD_S:g}]"  # the circle's velocity at t = 0 and 25 s
    lines = ['# name = "circle-cubic"', '# interpolation = "cubic"', f"# start_velocity = {speed}",
             f"# end_velocity = {speed}", "t_s,x_m,y_m,phi_rad"]
    lines += [f"{t:g},{x:.6f},{y:.6f},{p:.6f}" for t, x, y, p in way]
    (HERE / "circle_cubic.csv").write_text("\n".join(lines) + "\n")
    lines = ["t_s,x_m,y_m,phi_rad"]
    for k in range(2501):
        t = k / 100.0
        x, y, p = pose(t)
        p = math.atan2(math.sin(p), math.cos(p))
        lines.append(f"{t:.2f},{x:.7f},{y:.7f},{p:.7f}")
    (HERE / "circle_100hz.csv").write_text("\n".join(lines) + "\n")
    (HERE / "circle_samples.toml").write_text(
        "# The circle sampled at 100 Hz (headings wrapped as a planner gives them), fitted\n"
        '[trajectory]\nname = "circle-samples"\nsamples = "circle_100hz.csv"\n'
        "tolerance_m = 0.0001\ntolerance_rad = 0.001\n")


if __name__ == "__main__":
    main()
