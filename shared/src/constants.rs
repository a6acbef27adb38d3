//! Physical constants and defaults of docs/model.md §2–§4, defined once.

/// Resolver resolution: counts per revolution (single-turn absolute).
pub const RESOLVER_COUNTS_PER_REV: u32 = 614_400;
/// LVDT ADC width in bits.
pub const LVDT_BITS: u32 = 16;
/// LVDT full span in metres (±50.8 mm).
pub const LVDT_SPAN_M: f64 = 0.1016;
/// LVDT centre position in metres (code 0).
pub const LVDT_CENTRE_M: f64 = 0.227;
/// Lowest LVDT ADC code.
pub const LVDT_CODE_MIN: i32 = -32_768;
/// Highest LVDT ADC code.
pub const LVDT_CODE_MAX: i32 = 32_767;

/// Motor torque limits of the real test bed (base, elbow), N·m.
pub const MOTOR_TORQUE_LIMIT_NM: [f64; 2] = [240.0, 20.0];
/// Artificial torque limit the experiment used to protect its probe, N·m (docs/model.md §3).
pub const ARTIFICIAL_TORQUE_LIMIT_NM: [f64; 2] = [60.0, 15.0];

/// Link lengths l1, l2 in metres.
pub const L1_M: f64 = 0.35;
/// Link 2 length in metres.
pub const L2_M: f64 = 0.35;
/// Link 1 mass, kg.
pub const M1_KG: f64 = 5.0;
/// Elbow motor point mass, kg.
pub const MS_KG: f64 = 18.0;
/// Link 2 mass, kg.
pub const M2_KG: f64 = 4.0;
/// Mass of the mass–spring system, kg.
pub const M_KG: f64 = 2.0;
/// Spring stiffness, N/m.
pub const KS_N_PER_M: f64 = 1500.0;
/// Contact stiffness, N/m.
pub const KI_N_PER_M: f64 = 3.0e5;
/// Spring rest position x0, m (known to the controller).
pub const X0_M: f64 = 0.202;
/// Bench contact damping cI, N·s/m (10 % of critical; not in the paper).
pub const CI_BENCH: f64 = 155.0;
/// Bench mass damping cs, N·s/m (2 % of critical; not in the paper).
pub const CS_BENCH: f64 = 2.2;
/// Initial tip position xr(0), m.
pub const XR0_M: [f64; 2] = [0.008, 0.481];
/// Mass set point xmd, m.
pub const XMD_M: f64 = 0.232;
/// Tip set point along X2, xrd2 = ε, m.
pub const XRD2_M: f64 = 0.370;

/// True θr of docs/model.md §4, in the column order of §2.8.
pub const THETA_R_TRUE: [f64; 10] = [
    KI_N_PER_M * M1_KG / M_KG,
    KS_N_PER_M * M1_KG / M_KG,
    M1_KG,
    KI_N_PER_M * MS_KG / M_KG,
    KS_N_PER_M * MS_KG / M_KG,
    MS_KG,
    KI_N_PER_M * M2_KG / M_KG,
    KS_N_PER_M * M2_KG / M_KG,
    M2_KG,
    KI_N_PER_M,
];
/// True θdk = ks/KI.
pub const THETA_DK_TRUE: f64 = KS_N_PER_M / KI_N_PER_M;

/// Default plant RK4 substep, s (20 kHz).
pub const DEFAULT_SUBSTEP_S: f64 = 50e-6;
/// Default control period, s (2 kHz).
pub const DEFAULT_CONTROL_PERIOD_S: f64 = 0.5e-3;
/// Default command watchdog timeout, s. The VM stalls processes for up to ~100 ms at
/// worst; 250 ms survives that with margin while still stopping a dead controller fast.
pub const DEFAULT_WATCHDOG_TIMEOUT_S: f64 = 0.25;

/// The paper's reported steady-state |er1|, m.
pub const PAPER_ER1_M: f64 = 0.212e-3;
/// The paper's reported steady-state |er2|, m.
pub const PAPER_ER2_M: f64 = 5.77e-6;
/// The paper's reported steady-state |em|, m.
pub const PAPER_EM_M: f64 = 2.72e-6;
