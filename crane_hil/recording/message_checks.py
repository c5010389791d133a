"""What the readers of a recording (export, summary, plot) rely on in its messages, checked once as
the file is read, so a file another tool (or version) wrote wrongly is one error naming the topic
and the field instead of a KeyError, ValueError or IndexError somewhere in a reader.

A message is checked against its topic's schema (:data:`~crane_hil.recording.topics.TOPICS`, the
subset of JSON Schema used there: ``type``, ``properties``, ``items``, ``minItems``,
``maxItems``) and against :data:`READ_BY_READERS`, the values inside ``/meta``'s ``config`` and
``/events``' ``data`` that the readers use. A field may be missing (an older or partial recording:
its CSV column is empty), except ``t`` where the schema requires it: every reader places a message
by its time. Enumerations are not checked: the readers only copy those values; a boolean may be an
integer (the readers take it as a number).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from crane_hil.recording.topics import EVENTS, META, TOPICS

_NUMBER = {"type": "number"}
_NUMBER_OR_NULL = {"type": ["number", "null"]}

#: topic -> a schema of the nested values readers use that the topic's schema leaves open
READ_BY_READERS: dict[str, dict] = {
    META: {
        "properties": {
            "config": {
                "properties": {
                    "injury": {"type": "object", "properties": {"beta1": _NUMBER, "beta2": _NUMBER}},
                    "experiment": {"type": "object", "properties": {"target_z": _NUMBER_OR_NULL}},
                    "control": {
                        "type": "object",
                        "properties": {
                            "l_index": {"type": ["number", "array", "null"], "items": _NUMBER, "minItems": 6},
                            "strategy": {"type": ["string", "null"]},
                            "pattern": {"type": ["string", "null"]},
                        },
                    },
                }
            }
        }
    },
    EVENTS: {"properties": {"data": {"properties": {"detected_at": _NUMBER_OR_NULL}}}},
}

_KINDS = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, int),  # a bool, or 0 / 1 as some writers put it
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "null": lambda v: v is None,
}


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _problem(value: Any, schema: Mapping[str, Any], where: str) -> str | None:
    """What is wrong with ``value`` (at field path ``where``) against ``schema``; None if nothing."""
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        if not any(_KINDS[kind](value) for kind in kinds):
            return f"{where} = {_show(value)}: must be {' or '.join(kinds)}"
    if isinstance(value, list):
        low, high = schema.get("minItems", 0), schema.get("maxItems")
        if len(value) < low or (high is not None and len(value) > high):
            size = f"{low}" if low == high else f"at least {low}" if high is None else f"{low} to {high}"
            return f"{where} has {len(value)} items: must have {size}"
        items = schema.get("items")
        if items is not None:
            for i, item in enumerate(value):
                if (problem := _problem(item, items, f"{where}[{i}]")) is not None:
                    return problem
    if isinstance(value, dict):
        for key, sub in schema.get("properties", {}).items():
            if key in value and (problem := _problem(value[key], sub, f"{where}.{key}")) is not None:
                return problem
    return None


_TYPES = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": (bool, int),
    "integer": int,
    "number": (int, float),
    "null": type(None),
}


def _types(schema: Mapping[str, Any]) -> frozenset[type] | None:
    kinds = schema.get("type")
    if kinds is None:
        return None
    found: set[type] = set()
    for kind in [kinds] if isinstance(kinds, str) else kinds:
        python = _TYPES[kind]
        found.update(python if isinstance(python, tuple) else (python,))
    return frozenset(found)  # type(True) is bool, so bool is never taken for an int


def _compiled(schema: Mapping[str, Any]) -> Callable[[Any], bool]:
    """A fast yes/no for :func:`_problem` (a recording holds ~10^5 messages): ``type()`` lookups,
    and ``set(map(type, ...))`` for the arrays of plain items."""
    types = _types(schema)
    low, high = schema.get("minItems", 0), schema.get("maxItems")
    top = high if high is not None else float("inf")
    items = schema.get("items")
    plain = _types(items) if items is not None and set(items) <= {"type", "description"} else None
    each = _compiled(items) if items is not None and plain is None else None
    properties = tuple((key, _compiled(sub)) for key, sub in schema.get("properties", {}).items())

    def check(value: Any) -> bool:
        kind = type(value)
        if types is not None and kind not in types:
            return False
        if kind is list:
            if not low <= len(value) <= top:
                return False
            if plain is not None:
                return set(map(type, value)) <= plain
            return each is None or all(map(each, value))
        if kind is dict:
            for key, sub in properties:
                if key in value and not sub(value[key]):
                    return False
        return True

    return check


def _merged(topic: str) -> dict[str, Any]:
    schema = TOPICS[topic]
    extra = READ_BY_READERS.get(topic, {}).get("properties", {})
    properties = {**schema.get("properties", {})}
    for key, sub in extra.items():
        properties[key] = {**properties.get(key, {}), **sub}
    return {"type": "object", "properties": properties}


_FAST = {topic: _compiled(_merged(topic)) for topic in TOPICS}


def message_problem(topic: str, message: Any) -> str | None:
    """What is wrong with one message of ``topic``, in words naming the field; None if it is
    fine (a topic crane-hil does not know is not checked)."""
    schema = TOPICS.get(topic)
    if schema is None:
        return None
    timed = "t" in message or "t" not in schema.get("required", ()) if type(message) is dict else False
    if timed and _FAST[topic](message):
        return None
    if not isinstance(message, dict):
        return f"not a JSON object: {_show(message)}"
    if "t" in schema.get("required", ()) and "t" not in message:
        return "no field t (the run time, s)"
    for key, sub in _merged(topic)["properties"].items():
        if key in message and (problem := _problem(message[key], sub, key)) is not None:
            return problem
    return None
