"""examples/estimator_process.py that stops answering (alive, reading, silent) once the simulator's
clock passes QUIET_AFTER_US: a stalled estimator process, for tests/test_external_estimator.py."""
import importlib.util
import os
import sys

QUIET_AFTER_US = 20_000_000

spec = importlib.util.spec_from_file_location(
    "estimator_process", os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                      "examples", "estimator_process.py"))
example = importlib.util.module_from_spec(spec)
spec.loader.exec_module(example)
answer = example.Estimator.send


def send(self, t_us: int) -> None:
    if t_us <= QUIET_AFTER_US:
        answer(self, t_us)


example.Estimator.send = send
sys.exit(example.main())
