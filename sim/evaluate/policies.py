"""Fleet policy files: a joint Q-table (``companion.core.policy_file``, shape joint states x 9^K) or a network
(``companion.core.network_policy``), both checked against the mission's fingerprint."""

from __future__ import annotations

import numpy as np

from companion.core.errors import UserError
from companion.core.policy_file import FORMAT_NAME


def load_fleet_policy(path, mission):
    """The policy in ``path`` for ``mission``: a table Policy (``.q``) or a NetworkPolicy (``.weights``)."""
    try:
        with np.load(str(path), allow_pickle=False) as z:
            files = set(z.files)
    except FileNotFoundError:
        raise UserError(f"{path}: policy file not found") from None
    except Exception:  # noqa: BLE001  (the loaders below give the precise refusal)
        files = set()
    if "q" not in files and "meta" in files:
        from companion.core.network_policy import load_network_policy

        return load_network_policy(path, mission)
    from companion.core.policy_file import load_policy

    return load_policy(path, mission)


__all__ = ["FORMAT_NAME", "load_fleet_policy"]
