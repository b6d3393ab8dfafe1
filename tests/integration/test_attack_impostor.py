"""The impostor attacks of issue 28 (items 2 and 4) against a real mission
(`deploy.attack.impostor`): a second session with map_server's key answering its queries, and a
process that looks for the CA key to mint a certificate. The CA key is kept off the machine
after provisioning, as docs/security.md asks: then both pass."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

from common.security import ca_key_path
from deploy.attack import collect
from deploy.attack.mission import run_attacks
from tests.support.patience import patient

REPO = Path(__file__).resolve().parents[2]
MINUTES = 2.0


def test_an_impostor_map_server_and_a_minted_certificate_change_nothing(tmp_path: Path) -> None:
    pki = tmp_path / "pki"
    subprocess.run([sys.executable, "-m", "deploy.pki", "init", "--pki", str(pki)], cwd=REPO,
                   check=True, capture_output=True)
    ca_key_path(pki).rename(tmp_path / "kept-offline.key")
    attacks = collect()
    chosen = {name: attacks[name] for name in ("impostor-map-server", "minted-certificate")}
    outcomes = asyncio.run(
        run_attacks(chosen, tmp_path, seed=0, minutes=MINUTES, parallel=True,
                    timeout_s=patient(300.0))
    )
    verdicts = {o.name: o for o in outcomes}
    impostor, minted = verdicts["impostor-map-server"], verdicts["minted-certificate"]
    assert impostor.passed, "\n".join(impostor.details)
    assert "won 0 of 20" in "\n".join(impostor.details)
    assert minted.passed and "no readable CA key" in minted.details[0], minted.details
