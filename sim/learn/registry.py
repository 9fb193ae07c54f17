"""The network learners by name: their trainers and default hyper-parameters (``sim.learn.deep_q.DQNConfig``)."""

from __future__ import annotations

import dataclasses

from companion.core.errors import UserError
from sim.learn import dqfd, dqn, residual
from sim.learn.deep_q import DQNConfig

TRAINERS = {"dqn": dqn.train_dqn, "dqfd": dqfd.train_dqfd, "residual": residual.train_residual}
DEFAULTS = {"dqn": dqn.DEFAULTS, "dqfd": dqfd.DEFAULTS, "residual": residual.DEFAULTS}
NAMES = tuple(TRAINERS)


def configured(learner: str, overrides: dict, where: str = "--") -> DQNConfig:
    """The learner's defaults with ``overrides`` (field name -> value; None: the default), checked: a
    field the learner does not read, or a value out of range, is a UserError naming ``where`` + the field."""
    fields = {f.name: f for f in dataclasses.fields(DQNConfig)}
    given = {k: v for k, v in overrides.items() if v is not None}
    for name in given:
        if name not in fields:
            raise UserError(f"{_flag(where, name)}: unknown network learner key (expected one of: "
                            f"{', '.join(fields)})")
        if learner not in fields[name].metadata["learners"]:
            raise UserError(f"{_flag(where, name)}: not a parameter of the {learner} learner (only of "
                            f"{', '.join(fields[name].metadata['learners'])})")
    if "hidden" in given:
        given["hidden"] = tuple(given["hidden"])
    return dataclasses.replace(DEFAULTS[learner], **given).validated(where)


def _flag(where: str, name: str) -> str:
    return f"--{name.replace('_', '-')}" if where == "--" else f"{where}{name}"
