"""Backends by name: each stage (correspondence, tracking, depth) lists its backends as
"module:Class"; a backend class carries its settings as an `Options` dataclass (the one place its
defaults live) and is built as `Class(annotation, Class.Options(**options))`. Modules are imported
only when chosen, so a deep backend's packages are needed only by those who pick it."""

from __future__ import annotations

import dataclasses
import importlib

from lerobot_p3po.errors import P3POError


def backend_class(table: dict[str, str], stage: str, name: str):
    if name not in table:
        raise P3POError(f"unknown {stage} backend '{name}': use one of {', '.join(table)}")
    module, cls = table[name].split(":")
    return getattr(importlib.import_module(module), cls)


def build(table: dict[str, str], stage: str, name: str, annotation, options: dict | None):
    cls = backend_class(table, stage, name)
    known = {f.name for f in dataclasses.fields(cls.Options)}
    unknown = sorted(set(options or {}) - known)
    if unknown:
        raise P3POError(
            f"unknown {name} {stage} option(s) {unknown}: known ones are {', '.join(sorted(known)) or 'none'}"
        )
    return cls(annotation, cls.Options(**(options or {})))
