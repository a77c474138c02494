"""The runtime: one node per process, and the runners that give them transports and time.

A node is socket-free and clock-free: datagrams (bytes) in, datagrams out, wall time passed in
as an argument where a decision needs it. `SimNode` (sim_node.py), `EstimatorNode`
(estimator_node.py), `VehicleNode` (vehicle_node.py). Nothing outside a node touches its private
members; each has a small public status.

Runners own the wiring and the time:
- `sim_process.py`, `estimator_process.py`, `vehicle_process.py`: a node on UDP
  (`mavlink_bridge.transport`) with its process's clock: the three processes of `quadsitl run`;
- `lockstep.py`: the three nodes in one process, datagrams handed over in memory, in lockstep
  (`quadsitl fly --in-process`, sweeps, benchmarks, tests);
- `replay.py`: the estimator's core over a tlog (`mavlink_bridge.tlog.TlogReader`) on the
  log's clock (`quadsitl replay`).
Framing and parsing are `mavlink_bridge.codec`'s; units are converted in `mavlink_bridge.wire`.
"""


def chains():
    """`runtime.kernels`, the nodes' compiled chains, imported at a node's first need of them:
    importing a node does not import numba (replay's cores, for one, may run without it)."""
    from runtime import kernels
    return kernels
