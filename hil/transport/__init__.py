"""The transport: which bus a run or a node opens (`spec`: the bus spec, python-can's
configuration, the host-local default), the host-local udp bus with its kernel filter
(`udp`, `udp_filter`, `wakeup`), the copy-free in-process bus of `hil sim` (`local`), the
receive guard that survives its bus (`guard`) and a run's bus to itself (`isolation`).
It knows frames, never the protocol's messages."""
