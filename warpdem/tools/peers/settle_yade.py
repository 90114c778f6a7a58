"""warpdem "settle" benchmark scene as a Yade script (runs inside Yade, not importable from warpdem).

    yade -n -x -j1 settle_yade.py params.json result.json

``params.json`` and ``positions.txt`` come from ``warpdem.tools.peers.run.write_yade_case``. The script builds the
scene, runs ``settle_steps`` untimed steps, then ``repeats`` timed runs of ``steps`` steps, each timed with
``time.perf_counter`` around ``O.run``, and writes ``{version, wall_s (the shortest), wall_s_all, cpu_s_all
(process CPU times), steps, n, contacts_per_particle, neighbours_per_particle}``.

Model (what differs from LIGGGHTS' ``hertz tangential history rolling_friction epsd2``):
- Hertz-Mindlin by ``Ip2_FrictMat_FrictMat_MindlinPhys`` + ``Law2_ScGeom_MindlinPhys_Mindlin``; damping from
  the restitution e through the damping ratio beta = -ln e / sqrt(ln^2 e + pi^2), c = 2 beta sqrt(m k), without
  EDEM's / LIGGGHTS' factor sqrt(5/6); tangential damping uses the same e.
- Rolling: Mindlin's bending moment (``includeMoment``): an incremental spring of constant stiffness ``krot``
  capped at ``eta (R1 + R2)/2 |Fn|`` -- EPSD's spring and cap without its dashpot and with a constant, not
  overlap-dependent, stiffness (Yade's Mindlin has no EPSD model).
- Walls are ``utils.wall`` planes of the same FrictMat; the collider is ``InsertionSortCollider`` with its
  default Verlet distance (0.5 of the smallest radius); Newton's numerical damping is off.
"""

import json
import sys
import time

from yade import *  # noqa: F401,F403  (Yade's engines, O, utils live in this namespace inside Yade)
from yade import utils
import yade.config


def main(params_path, result_path):
    with open(params_path) as f:
        p = json.load(f)
    mat = O.materials.append(
        FrictMat(young=p["youngs"], poisson=p["poisson"], density=p["density"], frictionAngle=atan(p["friction"]))
    )
    side = p["box_side"]
    # Walls first, so sphere ids are n_walls ... n_walls + n - 1.
    walls = [
        utils.wall((0, 0, 0), axis=0, material=mat),
        utils.wall((side, 0, 0), axis=0, material=mat),
        utils.wall((0, 0, 0), axis=1, material=mat),
        utils.wall((0, side, 0), axis=1, material=mat),
        utils.wall((0, 0, 0), axis=2, material=mat),
    ]
    O.bodies.append(walls)
    first_sphere = len(walls)
    with open(p["positions_file"]) as f:
        centres = [tuple(float(v) for v in line.split()) for line in f if line.strip()]
    O.bodies.append([utils.sphere(c, p["radius"], material=mat) for c in centres])
    e = p["restitution"]
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()]),
        InteractionLoop(
            [Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()],
            [Ip2_FrictMat_FrictMat_MindlinPhys(en=e, es=e, krot=p["krot"], eta=p["eta"])],
            [Law2_ScGeom_MindlinPhys_Mindlin(includeMoment=True)],
        ),
        NewtonIntegrator(gravity=(0, 0, -p["gravity"]), damping=0.0),
    ]
    O.dt = p["dt"]
    if p["settle_steps"] > 0:  # O.run(0) would run without end
        O.run(p["settle_steps"], True)
    walls, cpus = [], []
    for _ in range(p["repeats"]):
        start, start_cpu = time.perf_counter(), time.process_time()
        O.run(p["steps"], True)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - start_cpu)
    # Untimed counts at the end of the timed part: sphere-sphere contacts (overlapping, counted at both
    # spheres) and all sphere-sphere pairs the collider tracks (the Verlet neighbours).
    contacts = neighbours = 0
    for i in O.interactions.all():
        if i.id1 < first_sphere or i.id2 < first_sphere:
            continue
        neighbours += 1
        if i.isReal:
            contacts += 1
    n = len(O.bodies) - first_sphere
    out = {
        "version": yade.config.version,
        "wall_s": min(walls),
        "wall_s_all": walls,
        "cpu_s_all": cpus,
        "steps": p["steps"],
        "n": n,
        "contacts_per_particle": 2.0 * contacts / n,
        "neighbours_per_particle": neighbours / n,
    }
    with open(result_path, "w") as f:
        json.dump(out, f)


main(sys.argv[1], sys.argv[2])
