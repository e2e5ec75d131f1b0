"""The recorder: preallocated time series of one run, channels fixed when the run starts (docs/design.md §8).

Channels (rows = recorded samples):

* ``t`` [s], ``q`` (nq), ``v``, ``a`` and ``tau`` (nv; ``tau`` is the applied actuation), ``ee_position``,
  ``ee_velocity`` (3, world);
* per surface ``contact.<name>.normal_force`` [N], ``.penetration`` [m], ``.friction`` (3) [N], ``.force``
  (3, normal + friction on the robot) [N], ``.sticking`` (0/1), ``.in_contact`` (bool);
  ``ee_force_sensor`` (3): the first surface's force plus the force of the actuators that act at the sensor
  frame (the *sensed* ones: the AVEE of :mod:`controllers.avee` is one) at this step (noise-free);
* ``force.<element>.<channel>`` for every passive element (suspension, tyres);
* ``active.<actuator>`` (the actuator's point forces) [N];
* ``info.<key>``: the controller's signals (added when a key first appears; earlier rows zero).

Aliases (no copies): ``contact_normal_force``, ``contact_friction``, ``contact_force`` are the first
surface's ``contact.<name>.*`` channels, and ``force.<surface>.<channel>`` its ``contact.<name>.<channel>``
(the 0.1 names).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fbmm.errors import ControllerError, SimulationError

__all__ = ["Recorder", "record_rows"]


def record_rows(n_steps: int, record_every: int) -> list[int]:
    """Relative step indices ``0, e, 2e, …`` and always the last one ``n_steps``."""
    rows = list(range(0, n_steps + 1, record_every))
    if rows[-1] != n_steps:
        rows.append(n_steps)
    return rows


class Recorder:
    """Preallocated logs of one run.

    Args:
        channels: channel name → (per-sample shape, dtype).
        steps: the relative step index of each row (:func:`record_rows`).
        aliases: alias name → channel name.
    """

    def __init__(self, channels: Mapping[str, tuple[tuple[int, ...], Any]], steps: list[int],
                 aliases: Mapping[str, str] | None = None) -> None:
        n = len(steps)
        self.arrays: dict[str, np.ndarray] = {name: np.zeros((n, *shape), dtype=dtype)
                                              for name, (shape, dtype) in channels.items()}
        self.aliases = dict(aliases or {})
        self._row_of = {k: i for i, k in enumerate(steps)}
        self.n_rows = n
        self.filled = 0

    def row_for(self, i: int) -> int | None:
        """The row of relative step ``i``, or None when that step is not recorded."""
        return self._row_of.get(i)

    def put(self, row: int, name: str, value: Any) -> None:
        """Write one sample of a channel.

        Raises:
            SimulationError: a channel the simulator did not set up, or a value of another shape (a force element
                whose ``values`` gained a key or changed shape after :meth:`~fbmm.ForceElement.bind`).
        """
        arr = self.arrays.get(name)
        try:
            if arr is None:
                raise KeyError(name)
            arr[row] = value
        except (KeyError, TypeError, ValueError):
            owner, _, channel = name.removeprefix("force.").rpartition(".")
            what = f"force element {owner!r} reported values[{channel!r}]" if name.startswith("force.") \
                else f"channel {name!r}"
            had = "which it did not have" if arr is None else \
                f"of shape {np.shape(value)}, not {arr.shape[1:]} as it had"
            raise SimulationError(f"{what} {had} when the simulator was set up; an element declares every channel "
                                  "in bind() (or __init__), with its shape, and keeps them") from None
        self.filled = max(self.filled, row + 1)

    def put_info(self, row: int, info: Mapping[str, Any], controller: str = "the controller") -> None:
        """Write the controller's signals (a new key gets its channel, zero before).

        Raises:
            ControllerError: a signal that is not a real number or array, or whose shape changed (``controller``
                names the controller in the message).
        """
        for key, signal in info.items():
            name = f"info.{key}"
            arr = self.arrays.get(name)
            try:
                value = np.asarray(signal)
                if value.dtype.kind not in "biuf":
                    raise TypeError
                if arr is None:
                    arr = self.arrays[name] = np.zeros((self.n_rows, *value.shape))
                if value.shape != arr.shape[1:]:
                    raise ValueError
                arr[row] = value
            except (TypeError, ValueError):
                shape = "the same shape at every call" if arr is None else f"shape {arr.shape[1:]} (its first shape)"
                text = repr(signal)
                raise ControllerError(controller, f"logged Command.info[{key!r}] = {type(signal).__name__} "
                                      f"{text if len(text) <= 60 else text[:57] + '...'}",
                                      f"a real number or array of {shape}") from None

    def q_row(self, row: int) -> np.ndarray:
        """The recorded ``q`` of a row."""
        return self.arrays["q"][row]

    def view(self, rows: int | None = None) -> dict[str, np.ndarray]:
        """Channels and aliases over the first ``rows`` rows (default: the filled ones), without copies."""
        n = self.filled if rows is None else rows
        out = {name: arr[:n] for name, arr in self.arrays.items()}
        for alias, name in self.aliases.items():
            if name in out:
                out[alias] = out[name]
        return out
