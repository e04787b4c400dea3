"""From a validated protocol to a ready executor: trajectory, limits, controllers, supervisor.

The one place that knows which controller runs a finger channel and with what gains, so the
command line, the apps and the fault campaign all run sessions the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from exo_driver.controllers import (
    MRAC_SIMULATION_GAINS,
    ChannelModel,
    Controller,
    HybridController,
    MRACController,
    PIController,
)
from exo_driver.model.kinematics import RESTORING_FORCE_N, DeviceModel
from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY, PumpParameters
from exo_driver.runtime.clock import Clock
from exo_driver.runtime.executor import Executor, ExecutorPlan, SessionSink
from exo_driver.runtime.rig_interface import Rig
from exo_driver.runtime.supervisor import SafetyLimits, Supervisor, SupervisorConfig
from protocols import Protocol, build_trajectory

#: PI gains for a finger channel (in FAM strain). The report's 2.35/0.28 were tuned on the
#: linear test bed; on the finger the tendon and the spring load the pump and those gains
#: leave every pose short (the report saw this too, section 5.2). These come from the
#: report's own procedure applied to the finger (docs/models.md, "Finger channels").
FINGER_PI_KP = 10.0
FINGER_PI_KI = 4.0
CONTROLLER_NAMES = ("pi", "mrac", "hybrid")
#: The tendon tension of a typical finger in mid-range (N); see finger_channel_model.
NOMINAL_JOINT_TENSION_N = 4.0


def safety_limits(protocol: Protocol) -> SafetyLimits:
    limits = protocol.range_limits
    mcp, pip, dip = limits.mcp, limits.pip, limits.dip
    return SafetyLimits(
        min_deg=(mcp.min_deg, pip.min_deg, dip.min_deg),
        max_deg=(mcp.max_deg, pip.max_deg, dip.max_deg),
        overshoot_tolerance_deg=protocol.overshoot_tolerance_deg,
        max_joint_speed_deg_s=protocol.max_joint_speed_deg_s,
    )


def make_channel_controllers(name: str = "pi") -> list[Controller]:
    if name == "pi":
        return [PIController(FINGER_PI_KP, FINGER_PI_KI, anti_windup=True) for _ in range(2)]
    if name == "mrac":
        return [MRACController(MRAC_SIMULATION_GAINS) for _ in range(2)]
    if name == "hybrid":
        return [HybridController(finger_channel_model()) for _ in range(2)]
    raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLER_NAMES)}")


def finger_channel_model() -> ChannelModel:
    """The hybrid controller's nominal model of a finger channel: the rig's pump with its
    friction boost, the device's FAM, and the load a finger puts on its tendon: the restoring
    spring plus a nominal joint tension (its integral learns the patient's real one)."""
    return ChannelModel(
        fam=DeviceModel().fam,
        pump=PumpParameters().with_report_friction(),
        load_n=RESTORING_FORCE_N + NOMINAL_JOINT_TENSION_N,
        boost_duty=REPORT_BREAKAWAY_DUTY,
    )


def build_executor(
    protocol: Protocol,
    rig: Rig,
    clock: Clock,
    controller: str = "pi",
    sinks: Sequence[SessionSink] = (),
    end_on_trip: bool = True,
    supervisor_config: SupervisorConfig | None = None,
    device: DeviceModel | None = None,
) -> Executor:
    """An executor for `protocol` on `rig`; raises SessionRefused if the plan breaks a limit."""
    device = device or DeviceModel()
    limits = safety_limits(protocol)
    plan = ExecutorPlan(build_trajectory(protocol), limits, make_channel_controllers(controller), device)
    config = supervisor_config or SupervisorConfig()
    # A serial link delivers telemetry at the loop's own rate with jitter: it may go quiet for
    # a few ticks without being lost (the link-loss check is its own, at 100 ms).
    gap = getattr(rig, "tolerated_gap_ticks", 0)
    if gap:
        config = replace(config, stale_ticks=config.stale_ticks + gap)
    supervisor = Supervisor(limits, device, config)
    return Executor(rig, plan, supervisor, clock, sinks, end_on_trip=end_on_trip)


def plan_refusal(protocol: Protocol) -> str | None:
    """Why the executor would refuse this plan on the nominal device before anything moves
    (SessionRefused: a predicted angle within the hard-limit guard), or None: what `protocol
    validate` and the editor say, so a protocol they accept is one `run` starts."""
    from exo_driver.runtime.clock import SyntheticClock
    from exo_driver.runtime.executor import SessionRefused

    try:
        build_executor(protocol, rig=None, clock=SyntheticClock())  # type: ignore[arg-type]  # never run
    except SessionRefused as refused:
        return str(refused)
    return None
