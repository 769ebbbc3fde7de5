/*
 * ctl_step.h -- the rest of the control core's API: ctl_diag, ctl_step (every phase in
 * order), and the size and version queries (contract in ctl_core.h).
 *
 * Part of the control core's translation unit, last (after ctl_output.h). Needs from the
 * generated code the law's law_diag (control_law.h), and from config.h
 * CTL_CONTROLLER_KIND_ID.
 */
#ifndef ARSSMC_CTL_STEP_H
#define ARSSMC_CTL_STEP_H

#include <stdint.h>

#include "ctl_phases.h"
#include "ctl_output.h"

CTL_NOINLINE void ctl_diag(const ctl_state *st, ctl_out *out)
{
    law_diag(st, out);
}

void ctl_step(ctl_state *st, const ctl_meas *meas, ctl_out *out)
{
    ctl_input(st, meas);
    ctl_reference(st);
    ctl_heun(st);
    ctl_law(st, out);
    for (uint8_t j = 0; j < 3; ++j) {
        const ctl_axis_in *a = &st->in[j];
        out->ref_pos[j] = a->ref_pos;
        out->ref_vel[j] = a->ref_vel;
        out->ref_acc[j] = a->ref_acc;
        out->vel[j] = a->vel;
    }
    ctl_output(st, out);
    ctl_diag(st, out);
}

uint16_t ctl_state_size(void)
{
    return (uint16_t)sizeof(ctl_state);
}

uint16_t ctl_out_size(void)
{
    return (uint16_t)sizeof(ctl_out);
}

uint16_t ctl_meas_size(void)
{
    return (uint16_t)sizeof(ctl_meas);
}

uint16_t ctl_abi_version(void)
{
    return (uint16_t)CTL_ABI_VERSION;
}

uint8_t ctl_controller_kind(void)
{
    return (uint8_t)CTL_CONTROLLER_KIND_ID;
}

#endif /* ARSSMC_CTL_STEP_H */
