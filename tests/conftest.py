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


def pytest_collection_modifyitems(session, config, items) -> None:
    """The files that hold slow tests first (those with the most slow test functions
    first); the order within a file stays.

    ``make test`` hands whole files to its two workers (``--dist loadfile``) in this
    order, so the long files start at once and the short ones fill in around them,
    instead of a long file starting late and running alone at the end.  The order is
    the same in every worker (xdist requires that): it depends only on the marks.
    """
    slow: dict[str, set[str]] = {}
    for item in items:
        names = slow.setdefault(item.nodeid.split("::")[0], set())
        if item.get_closest_marker("slow") is not None:
            names.add(item.originalname)
    first = {f: i for i, f in enumerate(sorted(slow, key=lambda f: -len(slow[f])))}
    items.sort(key=lambda item: first[item.nodeid.split("::")[0]])
