"""The perception runtime never imports its training package or the simulator.

Run in a fresh interpreter (the test process itself has imported both long before): import the
runtime modules and the service, load the committed weights and classify an image, then list
what got imported.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from tests.conftest import REPO

_CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import services.perception
    import services.perception.__main__
    import services.perception.localise
    import services.perception.service
    from services.perception.registry import load_classifier

    clf = load_classifier()
    label = clf.predict(np.full((128, 128, 3), 120, np.uint8)).label
    print(json.dumps({"label": label, "modules": sorted(sys.modules)}))
    """
)


def test_runtime_imports_neither_training_nor_pybullet():
    child = subprocess.run(
        [sys.executable, "-c", _CHILD],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=REPO,
    )
    out = json.loads(child.stdout)
    modules = out["modules"]
    assert "services.perception.service" in modules and out["label"]
    assert [m for m in modules if m.startswith("services.perception.training")] == []
    assert [m for m in modules if m.split(".")[0] in ("pybullet", "sim_bridge")] == []
