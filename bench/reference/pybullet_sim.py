"""Reference for `watchlearn bench sim`: the same work per env step in PyBullet (the paper's
simulator) — a Panda under IK position control holding an object (plus 30 particles in a cup
for pouring), 12 physics steps at 240 Hz, then two 256x256 RGB-D renders (getCameraImage with
the CPU TinyRenderer, as on a machine without a GPU). Prints one JSON line.

Run: .venv/bin/python bench/reference/pybullet_sim.py --task place --steps 200 --size 256
(pybullet comes from pip; `bash scripts/bench-sim` installs pybullet==3.2.7 into .venv and runs both)
"""

import argparse
import json
import math
import time

import pybullet as p
import pybullet_data


def box(half, pos, mass=0.0, rgba=(0.5, 0.5, 0.5, 1)):
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
    return p.createMultiBody(mass, col, vis, basePosition=pos)


def build(task):
    p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath())
    p.setGravity(0, 0, -9.81)
    p.setTimeStep(1.0 / 240.0)
    p.loadURDF("plane.urdf")
    panda = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True)
    ready = [0, -math.pi / 4, 0, -3 * math.pi / 4, 0, math.pi / 2, math.pi / 4]
    for j, q in enumerate(ready):
        p.resetJointState(panda, j, q)
    ee = 11
    hand_pos = p.getLinkState(panda, ee)[0]
    if task == "place":
        box([0.08, 0.08, 0.06], [0.6, 0.1, 0.06], rgba=(0.3, 0.4, 0.6, 1))
        obj = box([0.025, 0.01, 0.005], hand_pos, mass=0.01, rgba=(0.1, 0.1, 0.1, 1))
        p.createConstraint(panda, ee, obj, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    else:
        box([0.105, 0.085, 0.04], [0.45, 0.12, 0.04], rgba=(0.3, 0.4, 0.6, 1))
        # The cup: a base and four walls, one body, held by a fixed constraint.
        w, r, h = 0.004, 0.03, 0.1
        shapes = [([r + w, r + w, w / 2], [0, 0, -h / 2])]
        shapes += [([w / 2, r + w, h / 2], [s * (r + w / 2), 0, 0]) for s in (-1, 1)]
        shapes += [([r + w, w / 2, h / 2], [0, s * (r + w / 2), 0]) for s in (-1, 1)]
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * 5, halfExtents=[s[0] for s in shapes],
            collisionFramePositions=[s[1] for s in shapes])
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * 5, halfExtents=[s[0] for s in shapes],
            visualFramePositions=[s[1] for s in shapes])
        cup_pos = [hand_pos[0], hand_pos[1] - 0.034, hand_pos[2] - 0.035]
        cup = p.createMultiBody(0.1, col, vis, basePosition=cup_pos)
        p.createConstraint(panda, ee, cup, -1, p.JOINT_FIXED, [0, 0, 0], [0, -0.034, -0.035],
                           [0, 0, 0])
        ball = p.createCollisionShape(p.GEOM_SPHERE, radius=0.008)
        ball_vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.008, rgbaColor=(1, 0.8, 0.1, 1))
        for i in range(30):
            layer, k = divmod(i, 6)
            a = 2 * math.pi * k / 6
            pos = [cup_pos[0] + 0.016 * math.cos(a), cup_pos[1] + 0.016 * math.sin(a),
                   cup_pos[2] - h / 2 + 0.012 + 0.017 * layer]
            b = p.createMultiBody(0.002, ball, ball_vis, basePosition=pos)
            p.changeDynamics(b, -1, ccdSweptSphereRadius=0.008)
    return panda, ee, hand_pos


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", choices=["place", "pour"], default="place")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args()
    panda, ee, start = build(args.task)
    orn = p.getQuaternionFromEuler([math.pi, 0, 0])
    fov = 2 * math.degrees(math.atan(240 / 615))
    proj = p.computeProjectionMatrixFOV(fov, 1.0, 0.01, 5.0)
    views = [
        p.computeViewMatrix([0.5, -0.8, 0.42], [0.5, 0.0, 0.14], [0, 0, 1]),
        p.computeViewMatrix([1.2, 0.0, 0.48], [0.48, 0.0, 0.14], [0, 0, 1]),
    ]
    t0 = time.perf_counter()
    for step in range(args.steps):
        s = step / 20.0
        target = [start[0] + 0.1 * math.sin(s), start[1] + 0.1 * math.sin(0.7 * s),
                  start[2] - 0.05 * (1 - math.cos(s))]
        q = p.calculateInverseKinematics(panda, ee, target, orn)
        p.setJointMotorControlArray(panda, list(range(7)), p.POSITION_CONTROL, list(q[:7]))
        for _ in range(12):
            p.stepSimulation()
        for view in views:
            p.getCameraImage(args.size, args.size, view, proj, renderer=p.ER_TINY_RENDERER)
    elapsed = time.perf_counter() - t0
    print(json.dumps({"task": args.task, "steps": args.steps, "size": args.size,
                      "seconds": elapsed, "steps_per_s": args.steps / elapsed,
                      "pybullet_api_version": p.getAPIVersion()}))


if __name__ == "__main__":
    main()
