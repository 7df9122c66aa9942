"""A node: the runtime (`runtime`: one bus, the protocol, one adapter, a clock), its inbox of
valid inputs (`inbox`), the foreign traffic it meets (`foreign`), the adapters that put the
firmware or the plant behind it (`adapters`), the wiring of messages to their inputs and
outputs (`wiring`) and its step-time record (`timing`).

``hil.node.Node`` and the other names of the module ``hil.node`` before 0.2.0 are forwarded to
`hil.node.runtime` for one release, with a DeprecationWarning."""

from hil.legacy import forwarder

__getattr__ = forwarder(__name__, "hil.node.runtime")
