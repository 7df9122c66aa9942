"""Fault injection as data (docs/architecture.md, "How to add a fault"; docs/user-guide.md, "Faults").

`parse_fault` reads the CLI form ``KIND:key=value,...``, `fault_from_table` a scenario's
``[[faults]]`` table; both give a validated, frozen `FaultSpec` whose `text` is the canonical
form. The modules: `spec` and `checks` (grammar), `plan` (which fault acts where), `delivery`
(a node's port: drop, delay; blackout at the sender's port), `sender` (corrupt_crc,
freeze_counter, stuck_signal in the sender's stack), `plant` (sensor, actuator), `attack`
(spoof, replay, flood, error_frames from outside), `process` (kill, restart), `install` (all of
them on one node), `record` (``faults.jsonl``), `reaction` (the TCU's reaction to each fault in
metrics.json), `gateway` (`hil gateway`).
"""

from hil.faults.spec import FaultError, FaultSpec, build_fault, fault_from_table, parse_fault

__all__ = ["FaultError", "FaultSpec", "build_fault", "fault_from_table", "parse_fault"]
