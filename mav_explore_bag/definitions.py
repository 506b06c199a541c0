"""Message types by name, and their complete `ros2msg` definitions as rosbag2 stores them in MCAP schemas.

A complete definition is the type's .msg text, then each type it uses (recursively, once each) after a line of
80 '=' and a line 'MSG: pkg/msg/Type'. The .msg files come from the installed packages (ament index).
"""
from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

DELIMITER = "=" * 80
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
              "int64", "uint64", "string", "wstring"}
_ARRAY_OR_BOUND = re.compile(r"(<=\d+)?(\[[^\]]*\])?$")  # string<=10, float32[], int8[4], T[<=3]


class UnknownMessageType(LookupError):
    """A type whose Python module or .msg definition is not installed here."""


def split_type(name: str) -> tuple[str, str]:
    """'pkg/msg/Type' (or 'pkg/Type') -> ('pkg', 'Type')."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise UnknownMessageType(f"'{name}' is not a message type name (pkg/msg/Type)")


def import_message_type(name: str):
    package, type_name = split_type(name)
    try:
        return getattr(importlib.import_module(f"{package}.msg"), type_name)
    except (ImportError, AttributeError) as exc:
        raise UnknownMessageType(f"message type '{name}' is not installed here") from exc


def _msg_file(package: str, type_name: str) -> Path:
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        path = Path(get_package_share_directory(package)) / "msg" / f"{type_name}.msg"
    except PackageNotFoundError as exc:
        raise UnknownMessageType(f"package '{package}' is not installed here") from exc
    if not path.is_file():
        raise UnknownMessageType(f"no definition of '{package}/msg/{type_name}' ({path})")
    return path


def _dependencies(text: str, package: str) -> list[tuple[str, str]]:
    """The (package, Type) of every non-primitive field type of a .msg text, in order, once each."""
    found = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1]:
            continue  # a comment, a blank line or a constant (TYPE NAME=VALUE)
        field_type = _ARRAY_OR_BOUND.sub("", tokens[0])
        if field_type in PRIMITIVES:
            continue
        dep = (field_type.split("/")[0], field_type.split("/")[-1]) if "/" in field_type else (package, field_type)
        if dep not in found:
            found.append(dep)
    return found


def complete_definition(name: str) -> str:
    """The rosbag2 `ros2msg` schema text of a message type."""
    package, type_name = split_type(name)
    text = _msg_file(package, type_name).read_text()
    parts, seen = [text.rstrip("\n")], {(package, type_name)}
    pending = _dependencies(text, package)
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_text = _msg_file(*dep).read_text()
        parts.append(f"{DELIMITER}\nMSG: {dep[0]}/msg/{dep[1]}\n{dep_text.rstrip(chr(10))}")
        pending.extend(d for d in _dependencies(dep_text, dep[0]) if d not in seen)
    return "\n".join(parts) + "\n"
