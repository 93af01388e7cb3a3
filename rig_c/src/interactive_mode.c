/* Interactive mode: the host's CONFIGURE checked against the step linked in (B2H_INTERACTIVE),
 * and one step of it per period. Without a step every CONFIGURE is refused. */
#include <math.h>

#include "interactive_mode.h"
#include "wire.h"

#ifdef B2H_INTERACTIVE

enum { TORQUE_LOW = 3, TORQUE_HIGH = 4 }; /* the scaling's range in every interactive vector */

int b2h_mode_configure(b2h_rig *rig, const uint8_t *payload) {
    double values[B2H_PARAMETER_SIZE];
    unsigned i, count = b2h_get_u16(payload + 2);
    if (rig->session.running || payload[0] != B2H_INTERACTIVE_MODE || b2h_get_u32(payload + 4) != B2H_PARAMETER_LAYOUT)
        return B2H_REASON_NO_STEP;
    if (count != B2H_PARAMETER_SIZE) return B2H_REASON_PARAMETER_COUNT;
    for (i = 0; i < count; ++i) values[i] = b2h_get_f64(payload + B2H_CONFIGURE_HEAD + 8 * i);
    if (b2h_interactive_check_parameters(values, count) != 0) return B2H_REASON_PARAMETER_RANGE;
    /* the rig's own rule: the scaling's torque range inside the rig's */
    if (!(values[TORQUE_LOW] >= rig->config.torque_min_Nmm && values[TORQUE_LOW] < values[TORQUE_HIGH])
        || !(values[TORQUE_HIGH] <= rig->config.torque_max_Nmm))
        return B2H_REASON_PARAMETER_RANGE;
    b2h_interactive_set_parameters(&rig->step, values, count);
    b2h_interactive_reset(&rig->step, 0.0);
    return 0;
}

int b2h_mode_step(b2h_rig *rig, double theta_rad, double omega_rad_s, double measured_Nmm,
                  b2h_interactive_sample *sample) {
    b2h_output out;
    if (b2h_interactive_step(&rig->step, theta_rad, omega_rad_s, measured_Nmm, &out) != 0) return 1;
    sample->duty = out.alpha;
    sample->reference_Nmm = out.T_ref_Nmm;
    sample->depth = out.B2H_DEPTH_FIELD;
    sample->signal = out.B2H_SIGNAL_FIELD;
    sample->phase = out.phase;
    return 0;
}

#else

int b2h_mode_configure(b2h_rig *rig, const uint8_t *payload) {
    (void)rig;
    (void)payload;
    return B2H_REASON_NO_STEP;
}

int b2h_mode_step(b2h_rig *rig, double theta_rad, double omega_rad_s, double measured_Nmm,
                  b2h_interactive_sample *sample) {
    (void)rig, (void)theta_rad, (void)omega_rad_s, (void)measured_Nmm, (void)sample;
    return 1;
}

#endif
