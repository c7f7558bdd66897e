"""Imported once by the fork server (`dream.zygote`): what every agent, world and logger would
otherwise import on its own. Nothing here opens a session, starts a thread or sets up a solver.
"""

from __future__ import annotations

import gc
import importlib
import os

from base.runtime import THREAD_VARS

#: What the fleet's processes load, their lazy imports included: torch (the policy), PyG (the GNN
#: allocator), PyBullet (the world), MCAP and the Foxglove SDK (the logger), SciPy (maps and routes).
MODULES = (
    "agents.agent",
    "agents.controller",
    "allocator.gnn",
    "logs.logger",
    "foxglove",
    "mapping.paths",
    "scipy.ndimage",
    "scipy.sparse.csgraph",
    "world.core",
    "world.process",
    "zenoh",
)

for _var in THREAD_VARS:  # before numpy and torch read them: every fleet process is single-threaded
    os.environ.setdefault(_var, "1")
for _name in MODULES:
    importlib.import_module(_name)
# the default battery's model, discretised once for every agent's initial charge (no solver: that is
# each agent's own, set up after the fork)
importlib.import_module("agents.battery").prepare_battery("dfn")

#: Threads of the fork server when it last forked (set just before each fork, so read in the child).
threads_at_fork = 0


def _count_threads() -> None:
    global threads_at_fork
    threads_at_fork = len(os.listdir("/proc/self/task"))


os.register_at_fork(before=_count_threads)
# What is loaded now is never collected: the children's collector leaves these pages untouched
# (copy-on-write shares them only while nobody writes).
gc.freeze()
