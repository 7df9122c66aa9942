"""The shipped scenarios: one TOML file each in this folder (`hil.scenario` loads them).

The default scenario's name lives here, apart from `hil.scenario`, so the command line can show
it in its help without importing the scenario model (the plant and firmware parameters).
"""

DEFAULT_SCENARIO = "launch_flat"
