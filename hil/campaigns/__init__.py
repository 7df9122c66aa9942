"""The shipped campaign matrices: one TOML file each in this folder (`hil campaign NAME`)."""

from pathlib import Path

CAMPAIGN_DIR = Path(__file__).resolve().parent


def list_campaigns() -> list[str]:
    """Names of the matrices shipped in ``hil/campaigns``."""
    return sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml"))
