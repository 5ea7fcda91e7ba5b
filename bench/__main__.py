"""`make bench`: every benchmark section, in one run on this machine."""

from . import planner_bench, runtime_bench, slip_bench

if __name__ == "__main__":
    planner_bench.run()
    runtime_bench.run()
    slip_bench.run()
