"""Does the box bound take part in the singularity? One agent, its obstacle centred exactly
on its straight line, the line rotated by an angle phi from the x axis.

    python experiments/box_singularity.py [--angles 0,10,22.5,30,45,60,80,90] [--grid 10 10]
        [--out results/box_singularity]

The paper explains its singularity as controls "on the edge or vertex of the admissible
control set". The QP of a lone agent in front of an obstacle centred on its line is
mirror-symmetric about that line *if* its box |u_x|, |u_y| <= u_max is: the box is
symmetric about the axes and the diagonals only. At any other angle a box row that binds
can push the solution sideways, off the line, and out of the local minimum.

For every angle this plays the fixed CBF's whole grid (jcbf.sweep, one seed: the layout
has no perturbation) and reports the share of combinations that reach the goal, and, at
the grid's middle combination (zeta = 1, eta = 1.5), the largest distance of the agent
from its line, and the share of its steps where a box row binds (|u_x| or |u_y| =
u_max). The same again with the box removed (u_max = 1000 m/s, which never binds here)
separates what the box does from what floating-point rounding does: at 45 and 90
degrees the layout is symmetric in exact arithmetic but not in float32 (cos 90 deg is
6e-17, not 0), and the stall in front of the obstacle is an unstable equilibrium.
Writes OUT/results.json and OUT/table.md.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from jcbf import sweep
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.config import ControllerConfig
from jcbf.scenarios import AGENT_RADIUS, OBSTACLE_RADIUS, Scenario, validate_scenario

HALF_LENGTH = 2.2  # m from the obstacle centre to the start and to the goal
MIDDLE = (1.0, 1.0, 1.5, 1.5)
NO_BOX_U_MAX = 1000.0  # m/s: the box never binds (the CLF asks for at most ~1.1 m/s here)


def rotated_layout(angle_deg: float) -> Scenario:
    """One agent from -2.2 m to +2.2 m along direction `angle_deg` through an obstacle at
    the origin: start, centre and goal exactly collinear."""
    phi = math.radians(angle_deg)
    direction = np.array([math.cos(phi), math.sin(phi)])
    return validate_scenario(Scenario(
        name=f"collinear_{angle_deg:g}deg", starts=-HALF_LENGTH * direction[None],
        goals=HALF_LENGTH * direction[None], obstacles=np.zeros((1, 2)),
        agent_radii=np.array([AGENT_RADIUS]), obstacle_radii=np.array([OBSTACLE_RADIUS]),
        description=f"one agent, its line at {angle_deg:g} degrees through the obstacle"))


def line_distance(positions: np.ndarray, angle_deg: float) -> np.ndarray:
    """[T] distance (m) of each position [T, 2] from the line through the origin."""
    phi = math.radians(angle_deg)
    normal = np.array([-math.sin(phi), math.cos(phi)])
    return np.abs(positions @ normal)


def one_angle(angle: float, grid_size: tuple[int, int], controller: ControllerConfig) -> dict:
    scenario = rotated_layout(angle)
    grid = sweep.parameter_grid(num_zeta=grid_size[0], num_eta=grid_size[1])
    grid = np.concatenate([grid, np.asarray([MIDDLE])])  # the middle combination last
    result = sweep.run_sweep(scenario, grid, [0], controller)
    success = np.asarray(result.metrics["episode_success"])[:, 0]
    traj = result.trajectory(len(grid) - 1, 0)
    length = int(traj.length)
    positions = np.asarray(traj.positions)[: length + 1, 0]
    controls = np.asarray(traj.controls)[:length, 0]
    on_box = np.isclose(np.abs(controls), controller.u_max, atol=1e-5).any(axis=1)
    no_box = dataclasses.replace(controller, u_max=NO_BOX_U_MAX)
    free = sweep.run_sweep(scenario, grid, [0], no_box)
    free_success = np.asarray(free.metrics["episode_success"])[:, 0]
    return {"angle_deg": angle, "combinations": int(len(grid) - 1),
            "no_box_success_share": float(free_success[:-1].mean()),
            "success_share": float(success[:-1].mean()),
            "middle_success": bool(success[-1] > 0.5),
            "middle_max_line_distance_m": float(line_distance(positions, angle).max()),
            "middle_box_binding_share": float(on_box.mean()) if length else 0.0,
            "middle_steps": length}


def table(rows: list[dict]) -> str:
    lines = ["| line angle (deg) | grid combinations reaching the goal | middle (1, 1.5): "
             "reaches | its largest distance from the line (m) | its steps with a box row "
             "binding | without the box: combinations reaching the goal |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['angle_deg']:g} | {r['success_share']:.2f} | "
                     f"{'yes' if r['middle_success'] else 'no'} | "
                     f"{r['middle_max_line_distance_m']:.3g} | "
                     f"{r['middle_box_binding_share']:.2f} | "
                     f"{r['no_box_success_share']:.2f} |")
    return "\n".join(lines) + "\n"


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/box_singularity.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--angles", default="0,10,22.5,30,45,60,80,90")
    parser.add_argument("--grid", type=int, nargs=2, default=[10, 10], metavar=("NZ", "NE"))
    parser.add_argument("--out", default="results/box_singularity")
    args = parser.parse_args(argv)
    try:
        angles = [float(a) for a in args.angles.split(",") if a.strip()]
    except ValueError:
        raise InputError(f"--angles: {args.angles!r} is not a comma list of numbers") from None
    if not angles or not all(math.isfinite(a) for a in angles):
        raise InputError("--angles: give at least one finite angle in degrees")
    sweep.grid_axes(num_zeta=args.grid[0], num_eta=args.grid[1])  # validates --grid
    controller = ControllerConfig()
    rows = [one_angle(a, tuple(args.grid), controller) for a in angles]
    out = Path(args.out)
    write_json(out / "results.json", {"u_max": controller.u_max, "grid": args.grid,
                                      "middle": MIDDLE, "rows": rows}, "results.json")
    text = table(rows)
    write_text(out / "table.md", text, "table.md")
    write_text(out / "summary.md", "## The box bound and the collinear singularity\n\n"
               "One agent, its obstacle centred on its line, the line rotated by the angle "
               f"(experiments/box_singularity.py; u_max = {controller.u_max:g} m/s).\n\n"
               + text, "summary")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
