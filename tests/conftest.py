"""Settings of the whole test suite.

The compiled engine builds its kernels with ``OMNIROBOT_JIT_INLINE=never`` here
(docs/simulation.md §5): LLVM's calls in place of Numba-level inlining, the same
arithmetic (so the same bits; ``tests/test_engine.py`` checks this against the default
``"always"`` kernel) in about a third of the compile time, which is most of the
suite's time on a fresh machine.  The processes the tests start inherit it.  A run of
the suite that sets the variable itself keeps its value.
"""

import os

os.environ.setdefault("OMNIROBOT_JIT_INLINE", "never")

# the policy on skips: on CI (OMNIROBOT_CI set) a skipped test fails the run
from ci_policy import (  # noqa: E402, F401
    pytest_runtest_logreport,
    pytest_sessionfinish,
    pytest_terminal_summary,
)
