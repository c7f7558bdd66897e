import sys, math, numpy as np
from world.scenario import generate
from world.core import World
from agents.reactive import ReactivePolicy
from agents.tasks import TaskFollower
from agents.observation import Observation, goal_polar
def mission(n, seed, max_ticks=3000):
    spec = generate(n, seed)
    with World(spec) as w:
        pols = [ReactivePolicy() for _ in range(n)]
        tasks = [TaskFollower.for_robot(spec, k) for k in range(n)]
        for t in range(max_ticks):
            scans = w.scans()
            cmds = {}
            for k in range(n):
                r = w.robots[k]
                tasks[k].update(r.x, r.y)
                if tasks[k].phase == "home":
                    continue
                _, gx, gy = tasks[k].target
                d, a = goal_polar(r.x, r.y, r.yaw, gx, gy)
                cmds[k] = pols[k].act(Observation.from_raw(scans[k], d, a, r.v, r.omega))
            if all(tk.phase == "home" for tk in tasks):
                break
            w.step(cmds)
        return t, sum(r.collisions for r in w.robots), sum(tk.phase == "home" for tk in tasks)
n = int(sys.argv[1]); seeds = range(int(sys.argv[2]), int(sys.argv[3]))
bad = []
for s in seeds:
    t, c, h = mission(n, s)
    if c or h < n: bad.append((s, t, c, h))
    print(s, t, c, h, flush=True)
print("BAD", bad)
