"""Tasks: which components of the SE(3) tracking error e = [e_p; e_o] are controlled (THEORY §6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ControlError

COMPONENT_NAMES = ("x", "y", "z", "rx", "ry", "rz")
_PRESETS = {
    "planar_position": (0, 1),
    "position": (0, 1, 2),
    "pose": (0, 1, 2, 3, 4, 5),
    "orientation": (3, 4, 5),
}


@dataclass(frozen=True)
class Task:
    """A selection S (m × 6) of the error components for a tool frame.

    ``components`` is a preset name ("planar_position", "position", "pose",
    "orientation") or a list of component names from x, y, z, rx, ry, rz.
    """

    components: tuple[int, ...]
    frame: str | None = None

    @classmethod
    def of(cls, components="pose", frame: str | None = None) -> Task:
        if isinstance(components, str):
            if components not in _PRESETS:
                raise ControlError(f"task: components {components!r} unknown, expected one of "
                                   f"{', '.join(_PRESETS)} or a list of {', '.join(COMPONENT_NAMES)}")
            idx = _PRESETS[components]
        else:
            idx = []
            for c in components:
                if c not in COMPONENT_NAMES:
                    raise ControlError(f"task: component {c!r} unknown, expected one of {', '.join(COMPONENT_NAMES)}")
                idx.append(COMPONENT_NAMES.index(c))
            if len(set(idx)) != len(idx) or not idx:
                raise ControlError(f"task: components {list(components)} must be non-empty and distinct")
            idx = tuple(sorted(idx))
        return cls(tuple(idx), frame)

    @property
    def m(self) -> int:
        return len(self.components)

    @property
    def names(self) -> list[str]:
        return [COMPONENT_NAMES[i] for i in self.components]

    @property
    def selection(self) -> np.ndarray:
        """The m × 6 selection matrix S."""
        S = np.zeros((self.m, 6))
        S[np.arange(self.m), list(self.components)] = 1.0
        return S

    @property
    def index(self) -> np.ndarray:
        return np.asarray(self.components, dtype=np.int64)

    def check_model(self, model) -> None:
        """Refuse a task larger than the arm and a frame the model does not have."""
        if self.m > model.n:
            raise ControlError(f"task: {self.m} components ({', '.join(self.names)}) but the model "
                               f"{model.name!r} has only {model.n} joints; expected m ≤ n")
        model.frame(self.frame)
