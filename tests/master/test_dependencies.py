"""Dependency analysis on variable level: only outputs that drive a connection close loops."""

from __future__ import annotations

from dataclasses import dataclass, field

from ehss_fmi.master import Connection, VariableRef, analyze


@dataclass(frozen=True)
class _Output:
    name: str


@dataclass
class _Description:
    """The two methods of FmuDescription that analyze() uses."""

    dependencies: dict[str, set[str]] = field(default_factory=dict)

    def outputs(self):
        return tuple(_Output(n) for n in self.dependencies)

    def depends_on(self, output: str, input_: str) -> bool:
        return input_ in self.dependencies[output]


# The project's loop: plant outputs x (no feedthrough) and Q_L (feedthrough from u);
# the controller's u depends on x.
PLANT = _Description({"x": set(), "Q_L": {"u"}})
CONTROLLER = _Description({"u": {"x"}})
DESCRIPTIONS = {"plant": PLANT, "controller": CONTROLLER}
NAMES = ["plant", "controller"]


def test_unconnected_feedthrough_output_does_not_close_a_loop():
    deps = analyze(NAMES, [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
                   DESCRIPTIONS)
    assert deps.loops == ()
    assert deps.order == ("plant", "controller")
    assert deps.feedthrough == {"plant": False, "controller": True}
    assert deps.reread == {"plant": False, "controller": False}


def test_fed_back_feedthrough_output_is_a_loop():
    controller = _Description({"u": {"x", "Q_L"}})
    deps = analyze(NAMES, [Connection("plant.x", "controller.x"), Connection("plant.Q_L", "controller.Q_L"),
                           Connection("controller.u", "plant.u")],
                   {"plant": PLANT, "controller": controller})
    assert len(deps.loops) == 1
    assert set(deps.loops[0].members) == {"plant", "controller"}
    assert "controller.u->plant.u" in deps.loops[0].variables


def test_recorded_feedthrough_output_is_read_again_after_the_exchange():
    deps = analyze(NAMES, [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
                   DESCRIPTIONS, observed=[VariableRef("plant", "Q_L"), VariableRef("plant", "x")])
    assert deps.loops == ()
    assert deps.reread == {"plant": True, "controller": False}
