"""``python -m omnirobot.sim``: compile the kernels of every registered controller on the
omni robot (or load them from Numba's on-disk cache), and say how long it took: run it
once after installing to take the compile off the first real run."""

import time

from omnirobot.sim.engine import compile_engine

t0 = time.perf_counter()
kernels = compile_engine(warm=True)
t1 = time.perf_counter()
names = ", ".join(k.py_func.__qualname__.removeprefix("run_loop_") for k in kernels)
print(f"omnirobot compiled engine ready in {t1 - t0:.2f} s ({len(kernels)} kernels: {names})")
