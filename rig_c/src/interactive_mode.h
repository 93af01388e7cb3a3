/* Interactive mode (docs/rig-protocol.md, "Interactive mode"): CONFIGURE and the tissue step in the tick.
 * Mirrors bio2haptic/rig/interactive.py and the interactive parts of core.py. */
#ifndef B2H_INTERACTIVE_MODE_H
#define B2H_INTERACTIVE_MODE_H

#include "b2h_rig.h"

typedef struct {
    double duty, reference_Nmm, depth, signal, phase;
} b2h_interactive_sample;

/* A CONFIGURE payload already framed right: 0 and the step configured and at rest, or the
 * STATUS reason of the refusal (nothing of the vector taken). */
int b2h_mode_configure(b2h_rig *rig, const uint8_t *payload);

/* One step of the tissue: 0 and *sample, or 1 for an input that is not finite (state kept). */
int b2h_mode_step(b2h_rig *rig, double theta_rad, double omega_rad_s, double measured_Nmm,
                  b2h_interactive_sample *sample);

#endif
