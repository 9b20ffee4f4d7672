"""Shared fixtures only; helpers the tests import live in tests/_helpers.py."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera


@pytest.fixture
def horn_camera() -> Camera:
    return Camera.from_physical(18.0, 8.4, 1280, 1024)


@pytest.fixture
def horn_square() -> np.ndarray:
    return np.array([[-84.0, -84.0, 0.0], [84.0, -84.0, 0.0], [84.0, 84.0, 0.0], [-84.0, 84.0, 0.0]])
