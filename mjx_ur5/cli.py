"""Command-line flags generated from the config dataclasses (one source of truth).

Every field of EnvConfig, LearnerConfig and TrainConfig becomes a flag ``--field-name`` whose
help text is the field's docstring. Defaults depend on the JAX backend found (CPU or GPU,
``mjx_ur5.config.backend_defaults``) and any flag overrides them.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from typing import Any

from mjx_ur5.config import TEACHERS, RunConfig, TrainConfig, backend_defaults
from mjx_ur5.env.config import ACTION_MODES, PHYSICS, EnvConfig
from mjx_ur5.learner.agent import LearnerConfig
from mjx_ur5.messages import OneLineParser

SECTIONS = (("env", EnvConfig), ("learner", LearnerConfig), ("train", TrainConfig))


def field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (the string literal after each field) of a dataclass."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and \
                isinstance(getattr(nxt, "value", None), ast.Constant) and \
                isinstance(nxt.value.value, str):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_field(group, field: dataclasses.Field, hint, default: Any, doc: str) -> None:
    kwargs: dict[str, Any] = {"dest": field.name, "default": argparse.SUPPRESS}
    help_text = f"{doc} (default: {default})".replace("%", "%%")
    origin = typing.get_origin(hint)
    if hint is bool:
        kwargs["action"] = argparse.BooleanOptionalAction
    elif origin is tuple:
        args = typing.get_args(hint)
        kwargs["type"] = args[0]
        kwargs["nargs"] = "+" if (len(args) == 2 and args[1] is Ellipsis) else len(args)
        kwargs["metavar"] = args[0].__name__.upper()
    else:
        kwargs["type"] = hint
        if field.name == "algo":
            kwargs["choices"] = ("ddpg", "td3")
        if field.name == "teacher":
            kwargs["choices"] = TEACHERS
        if field.name == "action_mode":
            kwargs["choices"] = ACTION_MODES
        if field.name == "physics":
            kwargs["choices"] = PHYSICS
        if field.name == "success_rule":
            kwargs["choices"] = ("pose", "arrive")
    group.add_argument(_flag(field.name), help=help_text, **kwargs)


def build_parser(description: str, backend: str) -> argparse.ArgumentParser:
    """A parser with one flag per config field; defaults shown are those of ``backend``; a bad
    flag is one line of error (``OneLineParser``)."""
    parser = OneLineParser(description=description,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    presets = backend_defaults(backend)
    seen: set[str] = set()
    for section, cls in SECTIONS:
        group = parser.add_argument_group(f"{section} ({cls.__name__})")
        hints = typing.get_type_hints(cls)
        docs = field_docs(cls)
        base = cls()
        for field in dataclasses.fields(cls):
            if field.name in seen:
                raise RuntimeError(f"config field {field.name} is defined twice")
            seen.add(field.name)
            default = presets.get(section, {}).get(field.name, getattr(base, field.name))
            _add_field(group, field, hints[field.name], default, docs.get(field.name, ""))
    return parser


def config_from_args(args: argparse.Namespace, backend: str,
                     base: RunConfig | None = None) -> RunConfig:
    """RunConfig from the flags given, over ``base`` or else the backend's defaults.

    ValueError if the result is invalid.
    """
    given = vars(args)
    presets = backend_defaults(backend)
    parts = {}
    for section, cls in SECTIONS:
        if base is not None:
            values = dataclasses.asdict(getattr(base, section))
        else:
            values = dict(presets.get(section, {}))
        for field in dataclasses.fields(cls):
            if field.name in given:
                value = given[field.name]
                values[field.name] = tuple(value) if isinstance(value, list) else value
        parts[section] = cls(**values)
    return RunConfig(**parts)
