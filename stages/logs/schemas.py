"""ROS 2 message definitions (ros2msg text) of the raw logs, shared by both testbeds.

Standard types where they exist (geometry_msgs/msg/WrenchStamped, sensor_msgs/msg/JointState);
``mfm_msgs/msg/BioTac`` is modelled on the common ROS BioTac drivers (sr_robot_msgs/Biotac and
ll4ma biotac_sensors: int16 electrodes[19], pac[22], pdc, tdc, tac) with a std_msgs/Header, and
``mfm_msgs/msg/TrialEvent`` marks the phases of a tactile trial. Each schema is the .msg text
followed by its dependencies after a line of 80 '=' and ``MSG: pkg/Type``, as rosbag2 writes.
docs/raw-logs.md documents every field.
"""

from __future__ import annotations

SEP = "=" * 80

TIME = """int32 sec
uint32 nanosec"""

HEADER = """builtin_interfaces/Time stamp
string frame_id"""

VECTOR3 = """float64 x
float64 y
float64 z"""

WRENCH = """Vector3  force
Vector3  torque"""

BIOTAC = """# One 10 ms frame of a BioTac, raw 12-bit counts as the common ROS drivers publish them.
std_msgs/Header header  # stamp: end of the frame; frame_id: the sensor (left or right digit)
int16 pdc               # fluid pressure (about 100 Pa per count)
int16 tdc               # temperature
int16 tac               # thermal flux
int16[22] pac           # vibration, 22 samples over the frame (2.2 kHz)
int16[19] electrodes    # impedance of the 19 sensing electrodes"""

TRIAL_EVENT = """# A phase boundary of a tactile trial.
std_msgs/Header header  # stamp: when the phase boundary happened
string event            # grasp, baseline_start, baseline_end, perturbation_start,
                        # perturbation_end, release
uint32 trial_id         # unique within the session file
uint16 session
uint16 replicate
float64 commanded_angle # rad, in the x-y plane of the object's force/torque sensor
float64 speed           # m/s, commanded perturbation speed
float64 distance        # m, commanded perturbation length
string grip_level       # the protocol's grip level name ("low", "high", or "range")
float64 grip_force      # N, commanded grip force per digit"""

TENSION_CONTROL = """# One 2 ms step of a DLO tension controller (FT or FVT, 4.4), task frame.
std_msgs/Header header             # frame_id: the task frame ("task")
uint8 phase                        # index into the run's "phases" metadata list
bool active                        # the tension controller's output drives the arm
float64[3] force                   # measured DLO pull on the hand (calibrated wrist F/T), N
float64[3] force_reference         # FT: f* (eq. 4.16); FVT: NaN
float64 force_magnitude_reference  # f*, N
float64[3] velocity_reference      # FVT: x_dot* (eq. 4.17 or Algorithm 1); FT: 0, m/s
float64[3] u                       # FT: PD output (eq. 4.2); FVT: u_f * f_hat, m/s or 1
float64 u_f                        # FVT: PD output on the magnitude error (eq. 4.5); FT: NaN
float64[3] command_velocity        # sent to the motion controller (20 cm/s limit), m/s
float64 inverse_condition_number   # sigma_min / sigma_max of the 3 x 7 linear Jacobian
float64[3] grasp_position          # grasp point from the joint encoders, m"""

PHASE_EVENT = """# A phase boundary of a DLO manipulation run.
std_msgs/Header header  # stamp: when it happened
string phase            # e.g. step, wrap, phase1 ... phase4
string event            # start or end"""

CONTACT_EVENT = """# A boundary of a contact in a press recording (mfm ingest, "presses").
std_msgs/Header header  # stamp: when it happened
string event            # no_contact_start, no_contact_end, contact_start, contact_end
uint32 contact_id       # in recording order
string finger           # the BioTac in contact (its [[biotac]] name in the mapping)"""

POINT = """float64 x
float64 y
float64 z"""

QUATERNION = """float64 x
float64 y
float64 z
float64 w"""

POSE = """Point position
Quaternion orientation"""

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort"""


def _with_deps(text: str, *deps: tuple[str, str]) -> str:
    out = [text]
    for name, body in deps:
        out += [SEP, f"MSG: {name}", body]
    return "\n".join(out) + "\n"


_HDR_DEPS = (("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))

SCHEMAS: dict[str, str] = {
    "mfm_msgs/msg/BioTac": _with_deps(BIOTAC, *_HDR_DEPS),
    "mfm_msgs/msg/TrialEvent": _with_deps(TRIAL_EVENT, *_HDR_DEPS),
    "geometry_msgs/msg/WrenchStamped": _with_deps(
        "std_msgs/Header header\nWrench wrench", *_HDR_DEPS,
        ("geometry_msgs/Wrench", WRENCH), ("geometry_msgs/Vector3", VECTOR3)),
    "sensor_msgs/msg/JointState": _with_deps(JOINT_STATE, *_HDR_DEPS),
    "mfm_msgs/msg/TensionControl": _with_deps(TENSION_CONTROL, *_HDR_DEPS),
    "mfm_msgs/msg/PhaseEvent": _with_deps(PHASE_EVENT, *_HDR_DEPS),
    "mfm_msgs/msg/ContactEvent": _with_deps(CONTACT_EVENT, *_HDR_DEPS),
    "geometry_msgs/msg/PoseStamped": _with_deps(
        "std_msgs/Header header\nPose pose", *_HDR_DEPS, ("geometry_msgs/Pose", POSE),
        ("geometry_msgs/Point", POINT), ("geometry_msgs/Quaternion", QUATERNION)),
    "geometry_msgs/msg/PoseArray": _with_deps(
        "std_msgs/Header header\nPose[] poses", *_HDR_DEPS, ("geometry_msgs/Pose", POSE),
        ("geometry_msgs/Point", POINT), ("geometry_msgs/Quaternion", QUATERNION)),
}
