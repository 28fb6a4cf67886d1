import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

REPO = Path(__file__).resolve().parent.parent
SPOT = REPO / "examples" / "spot" / "spot.obj"


@pytest.fixture
def spot_path():
    return SPOT
