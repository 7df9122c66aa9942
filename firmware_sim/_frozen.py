"""`quick_init`: a faster ``__init__`` for a frozen dataclass built once per step.

A frozen dataclass's generated ``__init__`` sets every field through ``object.__setattr__``
(the frozen class refuses its own ``__setattr__``), about three times the cost of a plain
assignment: for the records the rig and the firmware build every 10 ms step (sensor samples,
typed messages, step inputs and outputs) that is a noticeable part of a step. `quick_init`
replaces it with one that stores the same values in the same places (the instance ``__dict__``,
or the slots of a ``slots=True`` class) and then calls ``__post_init__``: the same parameters,
defaults, default factories, checks and resulting object; the class stays frozen (assignment
after construction still raises `dataclasses.FrozenInstanceError`). Only what it can reproduce
is accepted: a class with keyword-only fields, ``init=False`` fields or init-only variables is
refused with TypeError at import.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, TypeVar

__all__ = ["quick_init"]

_T = TypeVar("_T", bound=type)


def quick_init(cls: _T) -> _T:
    """Give frozen dataclass `cls` the faster ``__init__`` of the module doc (a decorator, put
    above ``@dataclass``)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"quick_init: {cls.__name__} is not a frozen dataclass")
    target: type[Any] = cls  # its __init__ is read and replaced
    fields = dataclasses.fields(cls)
    if any(f.kw_only or not f.init for f in fields):
        raise TypeError(f"quick_init: {cls.__name__} has keyword-only or init=False fields")
    expected = list(inspect.signature(target.__init__).parameters)[1:]
    if expected != [f.name for f in fields]:  # e.g. an InitVar
        raise TypeError(f"quick_init: {cls.__name__}.__init__ takes more than its fields")
    if any(f.name.startswith("__qi") or f.name == "self" for f in fields):
        raise TypeError(f"quick_init: {cls.__name__} has a field name of the generated code")
    slots = "__slots__" in cls.__dict__
    namespace: dict[str, Any] = {"__qi_missing": dataclasses.MISSING}
    args, body = [], [] if slots else ["    __qi_dict = self.__dict__"]
    for i, f in enumerate(fields):
        if f.default is not dataclasses.MISSING:
            namespace[f"__qi_default{i}"] = f.default
            args.append(f"{f.name}=__qi_default{i}")
        elif f.default_factory is not dataclasses.MISSING:
            namespace[f"__qi_factory{i}"] = f.default_factory
            args.append(f"{f.name}=__qi_missing")
            body.append(f"    if {f.name} is __qi_missing:\n        {f.name} = __qi_factory{i}()")
        else:
            args.append(f.name)
        if slots:
            namespace[f"__qi_set{i}"] = cls.__dict__[f.name].__set__  # the slot's own setter
            body.append(f"    __qi_set{i}(self, {f.name})")
        else:
            body.append(f"    __qi_dict[{f.name!r}] = {f.name}")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    source = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body or ["    pass"]) + "\n"
    exec(compile(source, f"<quick_init {cls.__qualname__}>", "exec"), namespace)  # noqa: S102
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = target.__init__.__doc__
    target.__init__ = init
    return cls
