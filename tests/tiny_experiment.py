"""``python tests/tiny_experiment.py -m experiments.NAME ARGS``: the experiment command on
tests/test_experiments.py's tiny config (spring pipeline, a few steps) in place of the preset's, so that a
test can run the programs of ``--concurrent`` as the processes they are."""

import os
import runpy
import sys

sys.path[:0] = [os.path.dirname(os.path.abspath(__file__)), os.getcwd()]

if __name__ == "__main__":
    assert sys.argv[1] == "-m", sys.argv
    import experiments.common
    from test_experiments import tiny
    experiments.common.base_config = lambda args, env: tiny(env).replace(total_steps=int(args.steps))
    module = sys.argv[2]
    sys.argv = [module] + sys.argv[3:]
    runpy.run_module(module, run_name="__main__")
