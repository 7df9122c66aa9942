"""The rig's roles, one vocabulary: a role's name in the rig (``ecu``, as on the command line,
in a run folder's ``nodes/ecu.json`` and in fault targets) and its node in the DBC (``ECU``,
the sender and receiver names of the messages)."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["ROLES", "ROLE_NAMES", "Role"]


class Role(StrEnum):
    """A node of the rig; its value is the rig's name, `node` the DBC's."""

    ECU = "ecu"
    TCU = "tcu"
    PLANT = "plant"

    @property
    def node(self) -> str:
        """The DBC node name (a message's sender or receiver)."""
        return self.value.upper()

    @classmethod
    def of(cls, name: str) -> Role:
        """The role named `name` in either vocabulary (``tcu`` or ``TCU``)."""
        try:
            return cls(name.lower())
        except ValueError:
            raise ValueError(
                f"unknown role {name!r}: one of {', '.join(r.value for r in cls)}"
            ) from None


ROLES: tuple[Role, ...] = tuple(Role)
"""Every role, in the order the rig starts them (followers first, the plant, the master, last)."""
ROLE_NAMES: tuple[str, ...] = tuple(r.value for r in ROLES)
"""Their names in the rig (``ecu``, ``tcu``, ``plant``), in that order."""
