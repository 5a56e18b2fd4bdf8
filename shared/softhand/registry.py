"""One registry of services, one of experiments, and the stack a hand runs (declared once).

The CLI (`softhand run`, `softhand experiment`), the launcher (`softhand up`, Stack),
the supervisor (which services an experiment needs) and `experiment all` read
these; nothing else lists them. Modules are named, not imported: the library
never imports `softhand_services`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .contract import FINGERS
from .experiment_config import PAPER_EXPERIMENTS, ExperimentConfig


@dataclass(frozen=True)
class ServiceSpec:
    """A service: `softhand run <name>` runs `<module>.main(args)`."""

    name: str
    module: str
    help: str
    #: the sensor-to-valve chain; on a shared 2-core machine it must win the CPU over the recorder,
    #: the supervisor and test runners, or a scheduling stall trips the 100 ms stale-state vent
    realtime: bool = False
    per_finger: bool = False  # one process per finger: liveliness name `<name>-<i>`, `--finger i`
    stop_rank: int = 5  # launcher stop order, low first: whatever drives valves stops first and vents
    #: liveliness names its one process holds when it runs other services as nodes (hand-core); () = its own name
    holds: tuple[str, ...] = ()

    def instances(self) -> tuple[str, ...]:
        """Liveliness names of its processes on one hand."""
        return tuple(f"{self.name}-{i}" for i in FINGERS) if self.per_finger else (self.name,)


_S = "softhand_services"
SERVICES: dict[str, ServiceSpec] = {s.name: s for s in (
    ServiceSpec("router", f"{_S}.router.main", "the hand's Zenoh router", realtime=True, stop_rank=9),
    ServiceSpec("sim-board", f"{_S}.sim_board.main", "the simulated hand on a pty", realtime=True, stop_rank=4),
    ServiceSpec("board-io", f"{_S}.board_io.main", "serial link to the board", realtime=True, stop_rank=3),
    ServiceSpec("force-estimator", f"{_S}.force_estimator.main", "board/sensors -> finger states", realtime=True,
                stop_rank=2),
    ServiceSpec("finger-controller", f"{_S}.finger_controller.main", "PI force control of one finger",
                realtime=True, per_finger=True, stop_rank=1),
    ServiceSpec("recorder", f"{_S}.recorder.main", "everything on the bus into a Rerun recording", stop_rank=5),
    # board-io, force-estimator and the 3 controllers as nodes of one process (docs/decisions/0025)
    ServiceSpec("hand-core", f"{_S}.hand_core.main", "board-io, force-estimator and the finger-controllers "
                "in one process", realtime=True, stop_rank=1,
                holds=("board-io", "force-estimator", *(f"finger-controller-{i}" for i in FINGERS))),
)}
SUPERVISOR_RANK = 0  # the supervisor (not a `softhand run` service) stops before everything

#: the services a hand runs for control, in start order (the router before them, sim-board and recorder on demand)
HAND_STACK = ("board-io", "force-estimator", "finger-controller")
#: liveliness names every experiment on a hand needs (the sim-board too when simulated)
HAND_SERVICES = tuple(n for s in HAND_STACK for n in SERVICES[s].instances())
REALTIME_SERVICES = tuple(s.name for s in SERVICES.values() if s.realtime)


@dataclass(frozen=True)
class StackNode:
    """One process of a stack: its liveliness name, the service it runs and that process's own arguments."""

    name: str
    service: str
    args: tuple[str, ...] = ()
    holds: tuple[str, ...] = ()  # the liveliness names this process declares, when not just `name` (hand-core)

    @property
    def tokens(self) -> tuple[str, ...]:
        return self.holds or (self.name,)


def hand_stack(sim: bool = True, record: str | None = None, services: list[str] | None = None,
               router: bool = True, board: str = "python", sim_profile: str | None = None,
               router_config: str | None = None, recorder_args: list[str] | None = None,
               colocate: bool = False) -> list[StackNode]:
    """The processes of one hand: router, [sim-board], board-io, force-estimator, 3 controllers, [recorder].

    `colocate`: the hand's control chain (HAND_STACK) as ONE process, hand-core, whose nodes hold the
    same liveliness names and topics (docs/decisions/0025); the placement is decided here and nowhere else.

    `board` is the sim-board's board layer (`python`, or `firmware` in simavr); `sim_profile` its plant;
    `router_config` a host's own router config (LAN listeners, links to other hosts' routers);
    `recorder_args` more arguments of the recorder (which also starts it)."""
    wanted = list(services) if services else (["sim-board"] if sim else []) + list(HAND_STACK) + (
        ["recorder"] if record or recorder_args else [])
    if colocate:
        chain = [n for n in wanted if n in HAND_STACK]
        if chain and set(chain) != set(HAND_STACK):
            raise ValueError(f"colocate runs the whole chain ({', '.join(HAND_STACK)}) in one process, "
                             f"not a part of it ({', '.join(chain)})")
        if chain:
            at = wanted.index(chain[0])
            wanted = [n for n in wanted if n not in HAND_STACK]
            wanted.insert(at, "hand-core")
    nodes = [StackNode("router", "router", ("--zenoh-config", router_config) if router_config else ())] if router \
        else []
    for name in wanted:
        if name == "router":
            continue
        spec = SERVICES.get(name)
        if spec is None:
            raise ValueError(f"no service called {name!r} (have: {', '.join(SERVICES)})")
        if spec.per_finger:
            nodes += [StackNode(f"{name}-{i}", name, ("--finger", str(i))) for i in FINGERS]
        elif name == "recorder":
            nodes.append(StackNode(name, name, (("--record", str(record)) if record else ()) + tuple(recorder_args or ())))
        elif name == "sim-board":
            nodes.append(StackNode(name, name, (("--board", board) if board != "python" else ()) + (
                ("--sim-profile", sim_profile) if sim_profile else ())))
        else:
            nodes.append(StackNode(name, name, holds=spec.holds))
    return nodes


def stop_rank(name: str) -> int:
    """Stop order of a liveliness name (`finger-controller-2` ranks as finger-controller)."""
    if name == "supervisor":
        return SUPERVISOR_RANK
    for s in SERVICES.values():
        if name in s.instances() or name == s.name:
            return s.stop_rank
    return 10


@dataclass(frozen=True)
class ExperimentSpec:
    """An experiment: `softhand experiment <name>` runs module `softhand_services.supervisor.experiments.<module>`
    with a `config` (softhand.experiment_config, where each experiment registers itself)."""

    name: str
    module: str
    help: str
    config: type[ExperimentConfig]


# PAPER_EXPERIMENTS (what `experiment all` runs, in order) is declared beside the configs; re-exported here
__all__ = ["EXPERIMENTS", "HAND_SERVICES", "HAND_STACK", "PAPER_EXPERIMENTS", "REALTIME_SERVICES", "SERVICES",
           "ExperimentSpec", "ServiceSpec", "StackNode", "experiment_module", "hand_stack", "stop_rank"]

EXPERIMENTS: dict[str, ExperimentSpec] = {n: ExperimentSpec(n, c.module, c.help, c)
                                          for n, c in ExperimentConfig.REGISTRY.items()}


def experiment_module(name: str) -> str:
    return f"{_S}.supervisor.experiments.{EXPERIMENTS[name].module}"
