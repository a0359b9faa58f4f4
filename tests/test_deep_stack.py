"""GTSAM's recursion over a deep Bayes tree overflows the main thread's stack; the deep-stack thread holds it."""

import resource
import subprocess
import sys
import textwrap

import pytest

from fgnav.smoother.deep_stack import call_with_deep_stack, stack_bytes

N_CHAIN = 500_000  # a path-shaped Bayes tree this deep overflows an 8 MiB stack (measured)

CHAIN = textwrap.dedent(f"""
    import sys
    import gtsam
    import numpy as np

    def eliminate_chain():
        graph = gtsam.GaussianFactorGraph()
        one, unit = np.eye(1), gtsam.noiseModel.Unit.Create(1)
        graph.add(gtsam.JacobianFactor(0, one, np.zeros(1), unit))
        for k in range(1, {N_CHAIN}):
            graph.add(gtsam.JacobianFactor(k - 1, -one, k, one, np.zeros(1), unit))
        order = gtsam.Ordering()
        for k in range({N_CHAIN}):
            order.push_back(k)
        return graph.eliminateMultifrontal(order).size()  # natural order: a path of N_CHAIN - 1 cliques

    if sys.argv[1] == "main":
        print(eliminate_chain())
    else:
        from fgnav.smoother.deep_stack import call_with_deep_stack
        print(call_with_deep_stack({N_CHAIN} // 6, eliminate_chain))
""")


def _run(mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CHAIN, mode], capture_output=True, text=True, timeout=300)


def test_deep_tree_eliminates_on_the_deep_stack_thread():
    """A 500,000-level Bayes tree (the depth of a day's batch solve is of this order): eliminated on the thread
    sized for N_CHAIN / 6 keyframes of six variables; on an 8 MiB main-thread stack the same call crashes."""
    deep = _run("deep")
    assert deep.returncode == 0, deep.stderr[-2000:]
    assert int(deep.stdout.split()[-1]) == N_CHAIN - 1
    soft, _ = resource.getrlimit(resource.RLIMIT_STACK)
    if soft == resource.RLIM_INFINITY or soft > 8 * 2**20:
        pytest.skip(f"main-thread stack limit {soft} B is above 8 MiB: the crash it guards against needs a deeper tree")
    main = _run("main")
    assert main.returncode != 0, "the main thread's 8 MiB stack held the tree: the guard is not needed at this depth"


def test_result_and_exception_come_back_to_the_caller():
    assert call_with_deep_stack(10, lambda a, b=0: a + b, 2, b=3) == 5
    with pytest.raises(ValueError, match="bad"):
        call_with_deep_stack(10, lambda: (_ for _ in ()).throw(ValueError("bad")))
    assert stack_bytes(0) == 64 * 2**20
    assert stack_bytes(86_400) % 2**16 == 0 and stack_bytes(86_400) > 8 * 2**10 * 86_400
