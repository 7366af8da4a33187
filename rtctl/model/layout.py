"""Fixed layouts of every array that crosses a kernel boundary, and the status bits.

Kernels take flat float64 / int64 arrays; this module names every slot. It is the single
source of truth: kernels, the config builder, telemetry and tests import the names from here.
All values are SI (m, rad, kg, N, N m, s, Hz where stated).

Arrays
------
``model``  (MODEL_SIZE,)  geometry and inertia of the manipulator (one for the controller's
           model, one, possibly different, for the simulated plant).
``gains``  (GAIN_SIZE,)   controller gains, per axis [y, z, beta]; the blocks are declared in the
           controller table (``rtctl.model.controllers.GAINS``), the slots derived here.
``limits`` (LIM_SIZE,)    force, position, velocity, following-error and workspace limits.
``traj``   (TRAJ_SIZE,)   trajectory parameters (kind is in ``opts``).
``drive``  (DRV_SIZE,)    the drive train as the controller compensates it (friction, screw
           efficiency, force offset, amplifier bandwidth).
``params`` (PARAM_SIZE,)  the fused core's one parameter vector = model | gains | limits | traj |
           drive, at offsets OFF_MODEL, OFF_GAINS, OFF_LIMITS, OFF_TRAJ, OFF_DRIVE.
``opts``   (OPT_SIZE,) int64  choices (controller, law form, sigma form, ...).
``cstate`` (CS_SIZE,)     controller state (integrals, estimates, filters, warm starts) and
           the run's start (CS_START: start pose, start time, lead-in; set at activation).
``inp``    (IN_SIZE,)     one cycle's input: four measured slider positions, t, dt.
``out``    (OUT_SIZE,)    one cycle's output: four slider forces, then telemetry signals.
``ws``     (WS_SIZE,)     scratch, carved by the kernels; never read across calls.
``plant``  (PL_SIZE,)     simulated plant extras (friction, disturbance, encoders, saturation).
``pstate`` (PS_SIZE,)     plant state [q, qd, t, amplifier forces].

Status
------
Kernels return an int that is a bitwise OR of the ST_* flags below (0 = ok). A flag says
what happened; whether it trips a safe stop is the supervisor's decision (``ST_TRIP_DEFAULT``).
"""

from __future__ import annotations

# the controller table is data only (it imports no module of the project): the laws' codes
# (CTRL_*, re-exported below) and the gain declarations the GAIN_* slots derive from
from rtctl.model import controllers as _table

# ----------------------------------------------------------------------------- status bits
ST_OK = 0
ST_NOT_CONVERGED = 1 << 0     # iterative solver (FK) hit its iteration cap
ST_SINGULAR = 1 << 1          # a square-root argument <= 0 or a matrix not invertible
ST_NEAR_SINGULAR = 1 << 2     # workspace margin below its limit, or Jacobian badly conditioned
ST_NONFINITE = 1 << 3         # NaN or inf in an input, a state or an output
ST_ENCODER_FAULT = 1 << 4     # redundant-measurement residual above its limit
ST_FORCE_SATURATED = 1 << 5   # allocation met tau exactly but with a force at its limit
ST_ALLOC_INFEASIBLE = 1 << 6  # no force inside the limits gives tau: least task-space error used
ST_FORCE_LIMIT = 1 << 7       # a commanded slider force beyond its trip limit
ST_POSITION_LIMIT = 1 << 8    # task-space pose outside [qmin, qmax]
ST_VELOCITY_LIMIT = 1 << 9    # task-space velocity beyond vmax
ST_FOLLOWING_ERROR = 1 << 10  # |q_d - q| beyond the following-error limit
ST_BAD_INPUT = 1 << 11        # e.g. dt <= 0, wrong option value

STATUS_NAMES = {
    ST_NOT_CONVERGED: "not_converged",
    ST_SINGULAR: "singular",
    ST_NEAR_SINGULAR: "near_singular",
    ST_NONFINITE: "nonfinite",
    ST_ENCODER_FAULT: "encoder_fault",
    ST_FORCE_SATURATED: "force_saturated",
    ST_ALLOC_INFEASIBLE: "alloc_infeasible",
    ST_FORCE_LIMIT: "force_limit",
    ST_POSITION_LIMIT: "position_limit",
    ST_VELOCITY_LIMIT: "velocity_limit",
    ST_FOLLOWING_ERROR: "following_error",
    ST_BAD_INPUT: "bad_input",
}

# Flags that trip a safe stop unless the config says otherwise.
ST_TRIP_DEFAULT = (
    ST_NOT_CONVERGED | ST_SINGULAR | ST_NEAR_SINGULAR | ST_NONFINITE | ST_ENCODER_FAULT
    | ST_FORCE_LIMIT | ST_POSITION_LIMIT | ST_VELOCITY_LIMIT | ST_FOLLOWING_ERROR | ST_BAD_INPUT
)


def status_names(status: int) -> list[str]:
    """Names of the flags set in ``status`` (empty list for ST_OK)."""
    return [name for bit, name in STATUS_NAMES.items() if status & bit]


# ----------------------------------------------------------------------------- model
MODEL_MP = 0    # platform mass m_p [kg]
MODEL_MB1 = 1   # slider masses m_b1..m_b4 [kg]
MODEL_MB2 = 2
MODEL_MB3 = 3
MODEL_MB4 = 4
MODEL_ML1 = 5   # leg masses m_l1..m_l3 [kg]
MODEL_ML2 = 6
MODEL_ML3 = 7
MODEL_IP = 8    # platform inertia about the beta axis I_p [kg m^2]
MODEL_L1 = 9    # leg lengths L1..L3 [m]
MODEL_L2 = 10
MODEL_L3 = 11
MODEL_RP1 = 12  # platform joint radii r1..r3 (|P_i O'|) [m]
MODEL_RP2 = 13
MODEL_RP3 = 14
MODEL_RB1 = 15  # base joint radii R1..R3 (|B_i O|) [m]
MODEL_RB2 = 16
MODEL_RB3 = 17
MODEL_G = 18    # gravitational acceleration along -Z [m/s^2] (0 = no gravity)
MODEL_LEG_ROT = 19  # 1.0: include the legs' rotational inertia (plant only); 0.0: as the paper
MODEL_MR1 = 20  # reflected rotor inertia m_r,i = J_rotor,i (2 pi / lead_i)^2 per slider [kg] (4):
MODEL_MR2 = 21  # kinetic energy 1/2 m_r,i zs_i_dot^2, no weight (docs/model.md section 8)
MODEL_MR3 = 22
MODEL_MR4 = 23
MODEL_SIZE = 24

# ----------------------------------------------------------------------------- gains (per axis y, z, beta)
# Derived from the declarations of the controller table (rtctl.model.controllers.GAINS: key,
# length, unit, range, meaning): GAIN_<name> is the first slot of each block, in the table's
# order, and GAIN_SIZE their total. The recorded blocks (tests/test_controllers.py keeps them):
# GAIN_GAMMA 0, GAIN_LAMBDA 3, GAIN_K 6, GAIN_KW 9, GAIN_KF 12, GAIN_ADAPT 15, GAIN_PHI 18,
# GAIN_KSW 21, GAIN_KP 24, GAIN_KD 27, GAIN_TAUHAT_MAX 30 (per axis), GAIN_VEL_CUTOFF 33,
# GAIN_VEL_BANDWIDTH 34 (scalars).
globals().update(_table.gain_layout(_table.GAINS))
GAIN_SIZE: int

# ----------------------------------------------------------------------------- limits
LIM_FMAX = 0         # allocation upper bound per slider [N]
LIM_FMIN = 4         # allocation lower bound per slider [N]
LIM_PRELOAD = 8      # signed preload per slider [N]: +p keeps F >= p, -p keeps F <= -p, 0 none
LIM_FTRIP = 12       # trip when |F_i| exceeds this [N]
LIM_QMIN = 16        # task-space pose limits [m, m, rad]
LIM_QMAX = 19
LIM_VMAX = 22        # task-space speed limits [m/s, m/s, rad/s]
LIM_FE_MAX = 25      # following-error limit per axis [m, m, rad]
LIM_ENC_RES = 28     # encoder-consistency residual trip [m]
LIM_MARGIN_MIN = 29  # minimum normalised square-root argument S_i / L_i^2 (dimensionless)
LIM_COND_MAX = 30    # maximum condition number of J
LIM_FK_TOL = 31      # FK convergence tolerance on the pose step [m]
LIM_FK_ITER = 32     # FK iteration cap (stored as float)
LIM_SIZE = 33

# ----------------------------------------------------------------------------- trajectory
TRAJ_CENTER = 0    # circle centre (y, z) [m]
TRAJ_RADIUS = 2    # circle radius [m]
TRAJ_FREQ = 3      # revolutions per second [Hz]
TRAJ_PHASE = 4     # angle at t = 0 [rad]; the paper's circle starts at (r, 0): phase 0
TRAJ_BETA = 5      # constant beta reference [rad]
TRAJ_NPOINTS = 6   # test points on the circle (12 in the experiment)
TRAJ_MOVE_T = 7    # time to move between neighbouring test points [s]
TRAJ_DWELL_T = 8   # dwell at each test point [s]
TRAJ_LEAD_MIN = 9  # shortest lead-in [s] (trajectory.lead_in.min_duration); 0 = no lead-in
                   # (the paper's raw start). The planned one is run state: START_LEAD.
TRAJ_SINES_N = 3   # sines per axis of the kind sines (count, not a slot)
TRAJ_SINES_T = 10      # sines: length of the window [s] (at rest at the centre after it)
TRAJ_SINES_RAMP = 11   # sines: quintic ramp of the window at each end [s]
TRAJ_SINES_AMP = 12    # sines: amplitudes, axis-major (y, z, beta) x TRAJ_SINES_N [m, m, rad]
TRAJ_SINES_FREQ = 21   # sines: frequencies, same order [Hz]
TRAJ_SINES_PHASE = 30  # sines: phases, same order [rad]
TRAJ_SIZE = 39

# ----------------------------------------------------------------------------- start of a run
# Run state, not parameters: set when the trajectory is started (Core.activate), kept in the
# controller state at CS_START; the parameter arrays stay read-only.
START_P0 = 0       # lead-in start pose (y, z, beta): the measured pose at activation
START_T0 = 3       # time at which the trajectory (and the lead-in) starts [s]
START_LEAD = 4     # planned lead-in duration [s]; 0 = no lead-in
START_SIZE = 5

# ----------------------------------------------------------------------------- drive train (controller)
DRV_VISC = 0       # viscous friction per slider to compensate [N s/m] (4)
DRV_COUL = 4       # Coulomb friction per slider to compensate [N] (4)
DRV_VEPS = 8       # Coulomb smoothing speed v_eps [m/s]
DRV_ETA = 9        # ball-screw efficiency per slider (4), in (0, 1]
DRV_FOFF = 13      # force offset at the slider to compensate [N] (4)
DRV_AMP_BW = 17    # amplifier torque-loop bandwidth [Hz] (4); inf = no lag (gain check only)
DRV_SIZE = 21

# trajectory kinds (opts[OPT_TRAJ])
TRAJ_KIND_CIRCLE = 0
TRAJ_KIND_POINTS = 1
TRAJ_KIND_HOLD = 2   # hold the start pose START_P0 (used for start-up, tests and the gain check)
TRAJ_KIND_SINES = 3  # sum of sines per axis in a smooth window (identification excitation)

# ----------------------------------------------------------------------------- one parameter vector
OFF_MODEL = 0
OFF_GAINS = OFF_MODEL + MODEL_SIZE
OFF_LIMITS = OFF_GAINS + GAIN_SIZE
OFF_TRAJ = OFF_LIMITS + LIM_SIZE
OFF_DRIVE = OFF_TRAJ + TRAJ_SIZE
PARAM_SIZE = OFF_DRIVE + DRV_SIZE

# ----------------------------------------------------------------------------- options (int64)
OPT_CONTROLLER = 0   # CTRL_*
OPT_LAW = 1          # LAW_*
OPT_SIGMA = 2        # SIGMA_*
OPT_SWITCH = 3       # SWITCH_*
OPT_RHO_NORM = 4     # RHO_*
OPT_ALLOC = 5        # ALLOC_*
OPT_TRAJ = 6         # TRAJ_KIND_*
OPT_FK_EXCLUDE = 7   # 0: FK from all four sliders; n in 1..4: FK from the other three
OPT_VEL_EST = 8      # VEL_*
OPT_ADAPT = 9        # ADAPT_*
OPT_SIZE = 10

# CTRL_*: the laws' codes, defined beside their entries in rtctl.model.controllers
globals().update({n: v for n, v in vars(_table).items() if n.startswith("CTRL_")})

LAW_PRINTED = 0      # eq. (35) as printed
LAW_REACHING = 1     # the form that enforces the reaching law (33)

SIGMA_PAPER = 0      # eq. (29) as printed
SIGMA_PROJECTOR = 1  # n n^T (corrected eq. 27)

SWITCH_SGN = 0       # sgn(s)
SWITCH_SAT = 1       # sat(s / phi), boundary layer

RHO_NORM2 = 0        # k_w ||rho||_2 sgn(s) as printed
RHO_PER_AXIS = 1     # k_w |rho_i| sgn(s_i)

ALLOC_MIN_NORM = 0   # F = J (J^T J)^-1 tau (eq. 24), no limits
ALLOC_BOUNDED = 1    # exact minimum-norm F inside [FMIN, FMAX] (+ preload), else least task error

VEL_DIRTY = 0        # first-order filtered difference (dirty derivative)
VEL_DIFF = 1         # raw backward difference
VEL_TRACK = 2        # alpha-beta-gamma tracker (constant-acceleration model)

ADAPT_DIAG = 0       # tau_hat_dot_i = gamma_i (I + Gamma sigma)_ii s_i (the paper)
ADAPT_FULL = 1       # tau_hat_dot = gamma (I + Gamma sigma)^T s

# ----------------------------------------------------------------------------- controller state
CS_RHO = 0        # weighted-integral term rho (3)
CS_TAUHAT = 3     # adaptive estimate of tau_d (3)
CS_QPREV = 6      # previous measured pose (3)
CS_QDOT = 9       # filtered velocity estimate (3)
CS_QFK = 12       # FK warm start (3)
CS_INIT = 15      # 0 before the first cycle, 1 after
CS_ALPHA = 16     # last valid tangent angle (kept while the reference is at rest)
CS_QHAT = 17      # tracker position estimate (3); its velocity estimate is CS_QDOT
CS_AHAT = 20      # tracker acceleration estimate (3)
CS_START = 23     # the run's start (START_SIZE): START_P0, START_T0, START_LEAD at this offset
CS_SIZE = CS_START + START_SIZE

# ----------------------------------------------------------------------------- one cycle's input
IN_ZS = 0         # measured slider positions z1..z4 [m] (4)
IN_T = 4          # controller time [s]
IN_DT = 5         # time since the previous cycle [s]
IN_SIZE = 6

# ----------------------------------------------------------------------------- one cycle's output
OUT_F = 0         # slider forces F1..F4 [N] (4), the value to write
SIG_QD = 4        # desired pose (3)
SIG_QD_DOT = 7    # desired velocity (3)
SIG_QD_DDOT = 10  # desired acceleration (3)
SIG_Q = 13        # measured pose from FK (3)
SIG_QDOT = 16     # estimated velocity (3)
SIG_E = 19        # tracking error q_d - q (3)
SIG_EC = 22       # contour error e_c (scalar, signed) [m]
SIG_S = 23        # sliding surface s (3)
SIG_TAU = 26      # task-space command tau (3)
SIG_TAUHAT = 29   # estimate of tau_d (3)
SIG_RHO = 32      # weighted integral rho (3)
SIG_FK_RES = 35   # encoder-consistency residual [m]
SIG_FK_ITER = 36  # FK iterations used
SIG_MARGIN = 37   # smallest normalised square-root argument
SIG_COND = 38     # condition number of J
SIG_ALLOC_ERR = 39  # |J^T F - tau| after allocation
SIG_ALPHA = 40    # tangent angle alpha [rad]
OUT_SIZE = 41

OUT_NAMES = (
    ["F1", "F2", "F3", "F4"]
    + [f"qd_{a}" for a in "yzb"] + [f"qd_dot_{a}" for a in "yzb"] + [f"qd_ddot_{a}" for a in "yzb"]
    + [f"q_{a}" for a in "yzb"] + [f"qdot_{a}" for a in "yzb"] + [f"e_{a}" for a in "yzb"]
    + ["ec"] + [f"s_{a}" for a in "yzb"] + [f"tau_{a}" for a in "yzb"]
    + [f"tauhat_{a}" for a in "yzb"] + [f"rho_{a}" for a in "yzb"]
    + ["fk_res", "fk_iter", "margin", "cond", "alloc_err", "alpha"]
)
assert len(OUT_NAMES) == OUT_SIZE

# ----------------------------------------------------------------------------- scratch
WS_SIZE = 512

# ----------------------------------------------------------------------------- simulated plant
PL_VISC = 0        # viscous friction per slider [N s/m] (4)
PL_COUL = 4        # Coulomb friction per slider [N] (4)
PL_VEPS = 8        # Coulomb smoothing speed: F_c tanh(v / v_eps) [m/s]
PL_FSAT = 9        # actuator force saturation per slider [N] (4)
PL_CPM = 13        # encoder counts per metre per slider (4); 0 = no quantisation
PL_NOISE = 17      # encoder noise standard deviation [counts] (4)
PL_DIST_AMP = 21   # tau_d amplitude per axis [N, N, N m] (3)
PL_DIST_FREQ = 24  # tau_d frequency per axis [Hz] (3)
PL_DIST_PHASE = 27 # tau_d phase per axis [rad] (3)
PL_DIST_BIAS = 30  # tau_d constant part per axis (3)
PL_DT_SUB = 33     # integrator substep [s]
PL_ENC_OFFSET = 34 # additive encoder offset per slider [m] (4), for fault injection
PL_ETA = 38        # ball-screw efficiency per slider (4): slider force = eta * amplifier force
PL_FOFF = 42       # force offset at the slider [N] (4)
PL_AMP_BW = 46     # amplifier torque-loop bandwidth [Hz] (4); inf = no lag
PL_SIZE = 50

PS_Q = 0   # plant pose [y, z, beta]
PS_QD = 3  # plant velocity
PS_T = 6   # plant time [s]
PS_FAMP = 7  # amplifier output force per slider [N] (4), the state of the torque-loop lag
PS_SIZE = 11
