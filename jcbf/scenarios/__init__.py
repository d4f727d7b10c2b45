"""Scenarios: named layouts, scenario files and their validation (DESIGN section 3).

* :mod:`~jcbf.scenarios.types`: :class:`Scenario` (plain NumPy host data) and
  :func:`validate_scenario`;
* :mod:`~jcbf.scenarios.files`: the JSON schema of DESIGN 3 (:func:`load_scenario_file`,
  :func:`scenario_from_json`, :func:`scenario_to_json`, :func:`write_scenario_file`);
* :mod:`~jcbf.scenarios.named`: :data:`NAMED_SCENARIOS`, the built-in layouts, and
  :func:`get_scenario`;
* :mod:`~jcbf.scenarios.random_layout`: :func:`random_scenario`, large seeded random
  layouts at constant density (arena side :func:`arena_side`), and their names
  :func:`random_scenario_name` (``random(agents=N,obstacles=M,seed=S,...)``), which
  :func:`get_scenario` accepts like the named ones;
* :mod:`~jcbf.scenarios.circle`: :func:`circle_scenario`, the antipodal circle swap,
  named ``circle(agents=N,radius=R,seed=S)``.

The ``--scenario`` / ``--scenario-file`` flags are :mod:`jcbf.cli.common`'s.
"""

from jcbf.scenarios.circle import circle_name, circle_scenario
from jcbf.scenarios.files import (
    load_scenario_file,
    scenario_from_json,
    scenario_to_json,
    write_scenario_file,
)
from jcbf.scenarios.named import (
    NAMED_SCENARIOS,
    cross,
    cross_dense,
    generalization,
    get_scenario,
    narrow_passage,
    poc,
    scenario_list,
    singularity,
    singularity_collinear,
)
from jcbf.scenarios.random_layout import (
    arena_side,
    parse_random_name,
    random_scenario,
    random_scenario_name,
)
from jcbf.scenarios.types import (
    AGENT_RADIUS,
    MAX_STEPS,
    OBSTACLE_RADIUS,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    Scenario,
    ScenarioError,
    validate_scenario,
)

__all__ = [
    "AGENT_RADIUS", "MAX_STEPS", "NAMED_SCENARIOS", "OBSTACLE_RADIUS", "OPTIONAL_KEYS",
    "REQUIRED_KEYS", "Scenario", "ScenarioError", "arena_side", "circle_name",
    "circle_scenario", "cross", "cross_dense",
    "generalization", "get_scenario", "load_scenario_file", "narrow_passage",
    "parse_random_name", "poc", "random_scenario", "random_scenario_name", "scenario_list",
    "scenario_from_json", "scenario_to_json", "singularity", "singularity_collinear",
    "validate_scenario", "write_scenario_file",
]
