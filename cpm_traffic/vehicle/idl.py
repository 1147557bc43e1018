"""The IDL base of the message types: Cyclone DDS's when it is installed, else a stand-in.

:mod:`cpm_traffic.vehicle.messages` declares the lab's types once, as Cyclone DDS
``IdlStruct`` dataclasses, because the DDS transport sends exactly those classes. The
simulated fleet, the env, sweeps, reports and the viewer use the same classes for their
construction checks only: they never put a message on the wire, so they do not need
Cyclone DDS, which is the optional ``dds`` extra. Without it this module provides
stand-ins under the same names, so ``messages`` reads the same either way:

- ``IdlStruct``: a plain base of the dataclasses, taking ``typename=`` like Cyclone's;
  ``serialize``/``deserialize`` raise :class:`~cpm_traffic.extras.MissingExtra` naming
  the ``dds`` extra (the wire format is Cyclone's; there is no second encoder to drift);
- ``types``: ``int8`` .. ``uint64``, ``float32``/``float64`` as ``typing.Annotated`` aliases
  of ``int``/``float``, ``sequence[T]``/``array[T, n]`` as annotated lists;
- ``annotations``: ``final`` returns the class, ``key`` does nothing (both describe the
  wire format only).

Construction, validation (``__post_init__``), equality and ``repr`` come from
``dataclasses`` in both cases, so a message behaves the same with and without Cyclone.
"""

from __future__ import annotations

import typing

from cpm_traffic.extras import MissingExtra, install_hint

try:
    from cyclonedds.idl import IdlStruct, annotations, types

    HAVE_CYCLONEDDS = True
except ImportError as _exc:
    if not (_exc.name or "").startswith("cyclonedds"):
        raise
    HAVE_CYCLONEDDS = False

    def _no_wire_format(cls: type, what: str) -> MissingExtra:
        return MissingExtra(f"{what} a {cls.__name__} needs cyclonedds (the 'dds' extra): {install_hint('dds')}")

    class _NoIdl:
        """``IdlStruct.__idl__`` without Cyclone: the (de)serialiser that is not installed."""

        def __init__(self, cls: type):
            self.cls = cls

        def serialize(self, *args, **kwargs) -> bytes:
            raise _no_wire_format(self.cls, "serialising")

        def deserialize(self, *args, **kwargs):
            raise _no_wire_format(self.cls, "deserialising")

    class IdlStruct:  # type: ignore[no-redef]
        """Stand-in base of the message dataclasses (see the module docstring)."""

        __idl_typename__ = "IdlStruct"

        def __init_subclass__(cls, typename: str | None = None, **kwargs) -> None:
            super().__init_subclass__(**kwargs)
            cls.__idl_typename__ = typename or cls.__name__
            cls.__idl__ = _NoIdl(cls)

        def serialize(self, *args, **kwargs) -> bytes:
            raise _no_wire_format(type(self), "serialising")

        @classmethod
        def deserialize(cls, *args, **kwargs):
            raise _no_wire_format(cls, "deserialising")

    class types:  # type: ignore[no-redef]
        """The IDL primitive and collection types, as annotations only."""

        int8 = typing.Annotated[int, "int8"]
        int16 = typing.Annotated[int, "int16"]
        int32 = typing.Annotated[int, "int32"]
        int64 = typing.Annotated[int, "int64"]
        uint8 = typing.Annotated[int, "uint8"]
        uint16 = typing.Annotated[int, "uint16"]
        uint32 = typing.Annotated[int, "uint32"]
        uint64 = typing.Annotated[int, "uint64"]
        float32 = typing.Annotated[float, "float32"]
        float64 = typing.Annotated[float, "float64"]

        class sequence:
            def __class_getitem__(cls, item):
                subtype = item[0] if isinstance(item, tuple) else item
                return typing.Annotated[list[subtype], "sequence"]

        class array:
            def __class_getitem__(cls, item):
                return typing.Annotated[list[item[0]], "array"]

    class annotations:  # type: ignore[no-redef]
        """The IDL annotations the message types use; they describe the wire format only."""

        @staticmethod
        def final(cls):
            return cls

        @staticmethod
        def key(name: str) -> None:
            return None


__all__ = ["HAVE_CYCLONEDDS", "IdlStruct", "annotations", "types"]
