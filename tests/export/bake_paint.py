"""The known colour field of the bake tests (a module of its own: ``conftest`` names clash across test folders)."""
import numpy as np


def paint(X: np.ndarray) -> np.ndarray:
    """A smooth colour field of 3D points (N, 3) → (N, 3) in [0.1, 0.9] (the known answer of the bakes)."""
    return 0.5 + 0.4 * np.sin(np.c_[2.0 * X[:, 0] + 0.3, 2.5 * X[:, 1] + 1.0, 1.8 * X[:, 2] - 0.5])
