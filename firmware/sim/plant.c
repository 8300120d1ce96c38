/* plant.c: see plant.h. */
#include <math.h>
#include "plant.h"

void plant_default_params(plant_params_t *p)
{
    p->stroke_mm = 50.0;
    p->max_speed_mm_s = 20.0;
    p->lag_s = 0.030;
    p->backlash_mm = 0.05;
    p->load = 0.10;
    p->stall_at_mm = -1.0;
    p->noise_mv = 3.0;
    p->pot_mv_at_0 = 250.0;
    p->pot_mv_at_stroke = 4750.0;
    p->seed = 12345;
}

void plant_init(plant_t *pl, const plant_params_t *params, double start_mm)
{
    pl->p = *params;
    pl->rod_mm = start_mm;
    pl->motor_mm = start_mm;
    pl->speed_mm_s = 0.0;
    pl->lo_stop_mm = 0.0;
    pl->hi_stop_mm = params->stroke_mm;
    /* The obstacle blocks the rod on whichever side of it the rod starts. */
    if (params->stall_at_mm >= 0.0) {
        if (start_mm < params->stall_at_mm)
            pl->hi_stop_mm = fmin(pl->hi_stop_mm, params->stall_at_mm);
        else
            pl->lo_stop_mm = fmax(pl->lo_stop_mm, params->stall_at_mm);
    }
    pl->rng = params->seed ? params->seed : 1;
    pl->sensor_open = 0;
}

void plant_step(plant_t *pl, double drive, double dt_s)
{
    const plant_params_t *p = &pl->p;
    drive = fmax(-1.0, fmin(1.0, drive));
    /* Steady-state speed: the load eats part of the drive, whichever way the motor pushes. */
    double effective = fabs(drive) > p->load ? drive - copysign(p->load, drive) : 0.0;
    double target_speed = effective * p->max_speed_mm_s;
    double a = p->lag_s > 0 ? 1.0 - exp(-dt_s / p->lag_s) : 1.0;
    pl->speed_mm_s += a * (target_speed - pl->speed_mm_s);
    pl->motor_mm += pl->speed_mm_s * dt_s;

    /* Backlash: the rod moves only once the motor side has taken up the play. */
    double half = p->backlash_mm / 2.0;
    if (pl->motor_mm > pl->rod_mm + half)
        pl->rod_mm = pl->motor_mm - half;
    else if (pl->motor_mm < pl->rod_mm - half)
        pl->rod_mm = pl->motor_mm + half;

    /* Hard stops: the rod stops dead and holds the motor side with it. */
    if (pl->rod_mm > pl->hi_stop_mm) {
        pl->rod_mm = pl->hi_stop_mm;
        pl->motor_mm = fmin(pl->motor_mm, pl->rod_mm + half);
        if (pl->speed_mm_s > 0)
            pl->speed_mm_s = 0;
    } else if (pl->rod_mm < pl->lo_stop_mm) {
        pl->rod_mm = pl->lo_stop_mm;
        pl->motor_mm = fmax(pl->motor_mm, pl->rod_mm - half);
        if (pl->speed_mm_s < 0)
            pl->speed_mm_s = 0;
    }
}

static double uniform01(plant_t *pl)
{
    /* xorshift32: deterministic for a given seed */
    uint32_t x = pl->rng;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    pl->rng = x;
    return ((double)x + 0.5) / 4294967296.0;
}

double plant_pot_mv(plant_t *pl)
{
    const plant_params_t *p = &pl->p;
    if (pl->sensor_open)
        return 0.0;
    double mv = p->pot_mv_at_0 + (p->pot_mv_at_stroke - p->pot_mv_at_0) * pl->rod_mm / p->stroke_mm;
    if (p->noise_mv > 0) {
        double u1 = uniform01(pl), u2 = uniform01(pl);
        mv += p->noise_mv * sqrt(-2.0 * log(u1)) * cos(2.0 * M_PI * u2);
    }
    return mv;
}
