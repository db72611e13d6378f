"""`python tests/sweep_starts.py ARGS...`: `cosim ARGS` whose sweep points each append their
index to the file $SWEEP_STARTS as their run starts, in whichever process runs them. The patch
is made at the top of this module: a pool's workers have it forked from their parent, and a
spawned (or forkserver) worker imports its parent's main module, this one, as well."""
import os
import sys

from cosim.studies import sweep

_run = sweep.Runner.run


def _logged(self, point: dict, index: int) -> dict:
    with open(os.environ["SWEEP_STARTS"], "a") as f:  # one short append: whole lines, any process
        f.write(f"{index}\n")
    return _run(self, point, index)


sweep.Runner.run = _logged

if __name__ == "__main__":
    from cosim.cli import main
    sys.exit(main(sys.argv[1:]))
