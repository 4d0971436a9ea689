"""fmpy-driven co-simulation master for the FWMAV FMUs.

Knows the FMUs only through the interface contract (docs/interface.md,
:mod:`fwmav_cosim.contract`).
Run ``python -m fwmav_cosim --help``.
"""

from .contract import CLOSED_LOOP_CONNECTIONS, CONTRACT, check_fmu, contract_problems
from .errors import (ContractError, FmuStepError, OrchestratorError, ScenarioError, SspError)
from .master import RunResult, run_scenario
from .scenario import Scenario, load_scenario, resolve_scenario_path, with_overrides

__all__ = [
    "CONTRACT", "CLOSED_LOOP_CONNECTIONS", "check_fmu", "contract_problems",
    "OrchestratorError", "ScenarioError", "ContractError", "FmuStepError", "SspError",
    "Scenario", "load_scenario", "resolve_scenario_path", "with_overrides",
    "RunResult", "run_scenario",
]
