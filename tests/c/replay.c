/* Replays golden traces (fixtures/TRACE_FORMAT.md) through the C ABI of vla-corrector and checks every
 * step: the proof that the core links into a plain C controller.
 *
 *   cc -std=c11 -I core/ffi/include tests/c/replay.c libvla_corrector.a -lm -o replay
 *   ./replay fixtures/golden/monitor/NAME.trace ...
 *
 * Exit status 0 when every step of every trace matches, 1 otherwise. */
#include <math.h>
#include <stdalign.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "vla_corrector.h"

#define MAX_TOKENS 65536

static char *tok[MAX_TOKENS];
static size_t ntok;
static char *line;
static size_t line_cap;

/* Reads the next non-comment, non-blank line into tok[0..ntok). Returns 0 at end of file. */
static int next_line(FILE *f) {
    for (;;) {
        if (getline(&line, &line_cap, f) < 0) return 0;
        ntok = 0;
        for (char *t = strtok(line, " \t\r\n"); t && ntok < MAX_TOKENS; t = strtok(NULL, " \t\r\n")) tok[ntok++] = t;
        if (ntok > 0 && tok[0][0] != '#') return 1;
    }
}

static double num(const char *s) {
    char *end;
    double v = strtod(s, &end);
    if (*end != '\0') {
        fprintf(stderr, "not a number: %s\n", s);
        exit(2);
    }
    return v;
}

static int same(double a, double b, double tol) {
    return (isnan(a) && isnan(b)) || a == b || fabs(a - b) <= tol;
}

/* The replay predictor: copies the prediction recorded for the current step. */
typedef struct {
    const float *p;
    size_t len;
} Recorded;

static int replay_predict(void *ctx, const float *z, size_t z_len, const float *a, size_t a_len, float *out,
                          size_t out_len) {
    (void)z, (void)z_len, (void)a, (void)a_len;
    const Recorded *r = ctx;
    if (r->len != out_len) return 1;
    memcpy(out, r->p, out_len * sizeof(float));
    return 0;
}

/* Whether the config line just parsed has the key motion_floor (then every report has an `n` line). */
static int floor_key;

static void parse_config(VlacConfig *c) {
    floor_key = 0;
    for (size_t i = 1; i + 1 < ntok; i += 2) {
        const char *k = tok[i], *v = tok[i + 1];
        if (!strcmp(k, "window")) c->window = (uint32_t)num(v);
        else if (!strcmp(k, "lambda_on")) c->lambda_on = num(v);
        else if (!strcmp(k, "lambda_off")) c->lambda_off = num(v);
        else if (!strcmp(k, "mad_scale")) c->mad_scale = num(v);
        else if (!strcmp(k, "mad_min")) c->mad_min = num(v);
        else if (!strcmp(k, "floor")) c->floor = num(v);
        else if (!strcmp(k, "min_scores")) c->min_scores = (uint32_t)num(v);
        else if (!strcmp(k, "warmup_threshold")) c->warmup_threshold = num(v);
        else if (!strcmp(k, "ewma_alpha")) c->ewma_alpha = num(v);
        else if (!strcmp(k, "window_includes_current")) c->window_includes_current = num(v) != 0;
        else if (!strcmp(k, "clip_history_in_alert")) c->clip_history_in_alert = num(v) != 0;
        else if (!strcmp(k, "counter_rule"))
            c->counter_rule = !strcmp(v, "consecutive") ? VLAC_COUNTER_CONSECUTIVE : VLAC_COUNTER_HYSTERESIS;
        else if (!strcmp(k, "trigger_margin")) c->trigger_margin = num(v);
        else if (!strcmp(k, "patience")) c->patience = (uint32_t)num(v);
        else if (!strcmp(k, "jump_trigger")) c->jump_trigger = num(v);
        else if (!strcmp(k, "reset_steps")) c->reset_steps = (uint32_t)num(v);
        else if (!strcmp(k, "cooldown")) c->cooldown = (uint32_t)num(v);
        else if (!strcmp(k, "hard_margin")) c->hard_margin = num(v);
        else if (!strcmp(k, "hard_steps")) c->hard_steps = (uint32_t)num(v);
        else if (!strcmp(k, "motion_floor")) c->motion_floor = num(v), floor_key = 1;
        else {
            fprintf(stderr, "unknown config key %s\n", k);
            exit(2);
        }
    }
}

static int same_config(const VlacConfig *a, const VlacConfig *b) {
    return a->window == b->window && a->lambda_on == b->lambda_on && a->lambda_off == b->lambda_off &&
           a->mad_scale == b->mad_scale && a->mad_min == b->mad_min && a->floor == b->floor &&
           a->min_scores == b->min_scores && a->warmup_threshold == b->warmup_threshold &&
           a->ewma_alpha == b->ewma_alpha && a->window_includes_current == b->window_includes_current &&
           a->clip_history_in_alert == b->clip_history_in_alert && a->counter_rule == b->counter_rule &&
           a->trigger_margin == b->trigger_margin && a->patience == b->patience &&
           a->jump_trigger == b->jump_trigger && a->reset_steps == b->reset_steps && a->cooldown == b->cooldown &&
           a->hard_steps == b->hard_steps && (a->hard_steps == 0 || a->hard_margin == b->hard_margin) &&
           a->motion_floor == b->motion_floor;
}

static const char *state_name(VlacState s) {
    return s == VLAC_STATE_WARMUP ? "warmup" : s == VLAC_STATE_NORMAL ? "normal" : "alert";
}

static const char *event_name(VlacEvent e) {
    return e == VLAC_EVENT_NONE ? "none" : e == VLAC_EVENT_INTERRUPT ? "interrupt" : "recovered";
}

/* Compares a report with the `r` line in tok. Returns 1 when they agree. */
static int check_report(const VlacReport *r, double tol, const char *where, long step) {
    int defined = strcmp(tok[1], "u") != 0;
    int ok = (r->score_kind == VLAC_SCORE_DEFINED) == defined && (!defined || same(r->score, num(tok[1]), tol)) &&
             same(r->smoothed, num(tok[2]), tol) && same(r->t_on, num(tok[3]), tol) &&
             same(r->t_off, num(tok[4]), tol) && r->counter == (uint32_t)num(tok[5]) &&
             !strcmp(state_name(r->state), tok[6]) && !strcmp(event_name(r->event), tok[7]);
    if (!ok)
        fprintf(stderr, "%s step %ld: got E %.17g e %.17g T_on %.17g T_off %.17g c %u %s %s; want %s %s %s %s %s %s %s\n",
                where, step, r->score, r->smoothed, r->t_on, r->t_off, r->counter, state_name(r->state),
                event_name(r->event), tok[1], tok[2], tok[3], tok[4], tok[5], tok[6], tok[7]);
    return ok;
}

/* Compares the norms of a report with the `n` line in tok (within tol relative; `u u` = none computed) and
 * the still kind with its third token. Returns 1 when they agree. */
static int check_norms(const VlacReport *r, const char *where, long step) {
    int none = !strcmp(tok[1], "u");
    int still = !strcmp(tok[3], "still");
    int ok = none ? isnan(r->motion_norm) && isnan(r->prediction_norm)
                  : same(r->motion_norm, num(tok[1]), 1e-12 * fabs(num(tok[1]))) &&
                        same(r->prediction_norm, num(tok[2]), 1e-12 * fabs(num(tok[2])));
    ok = ok && (r->score_kind == VLAC_SCORE_STILL) == still;
    if (!ok)
        fprintf(stderr, "%s step %ld: got norms %.17g %.17g kind %d; want %s %s %s\n", where, step, r->motion_norm,
                r->prediction_norm, (int)r->score_kind, tok[1], tok[2], tok[3]);
    return ok;
}

static float *floats(size_t *len) {
    float *v = malloc((ntok - 1) * sizeof(float) + 1);
    for (size_t i = 1; i < ntok; i++) v[i - 1] = (float)num(tok[i]);
    *len = ntok - 1;
    return v;
}

/* Replays one trace; returns the number of mismatches (or 1 for a broken file). */
static int replay(const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        perror(path);
        return 1;
    }
    int monitor_kind = 0, failures = 0;
    long steps = 0, step = 0, guided = 0, normed = 0, reported = 0;
    size_t k = 0, tokens = 0, dim = 0, action = 0;
    VlacConfig cfg;
    memset(&cfg, 0, sizeof cfg);
    char preset[64] = "";
    while (next_line(f)) {
        if (!strcmp(tok[0], "kind")) monitor_kind = !strcmp(tok[1], "monitor");
        else if (!strcmp(tok[0], "config")) parse_config(&cfg);
        else if (!strcmp(tok[0], "preset")) snprintf(preset, sizeof preset, "%s", tok[1]);
        else if (!strcmp(tok[0], "dims")) {
            k = (size_t)num(tok[1]), tokens = (size_t)num(tok[2]), dim = (size_t)num(tok[3]), action = (size_t)num(tok[4]);
        } else if (!strcmp(tok[0], "steps")) {
            steps = (long)num(tok[1]);
            break;
        }
    }
    VlacConfig want;
    if (!strcmp(preset, "paper") || !strcmp(preset, "reference_eval")) {
        if (!strcmp(preset, "paper")) vlac_config_paper(&want);
        else vlac_config_reference_eval(&want);
        if (!same_config(&cfg, &want)) {
            fprintf(stderr, "%s: config differs from the %s preset of the library\n", path, preset);
            failures++;
        }
    }

    alignas(64) static unsigned char mem[1 << 16];
    VlacDetector *det = NULL;
    VlacMonitor *mon = NULL;
    float *storage = NULL;
    Recorded rec = {NULL, 0};
    VlacStatus st;
    if (monitor_kind) {
        size_t need;
        if (vlac_monitor_size() > sizeof mem || vlac_monitor_storage_len(k, tokens, dim, action, &need) != VLAC_OK) {
            fprintf(stderr, "%s: cannot size the monitor\n", path);
            return 1;
        }
        storage = malloc(need * sizeof(float));
        st = vlac_monitor_init(mem, sizeof mem, storage, need, k, tokens, dim, action, &cfg, replay_predict, &rec, &mon);
    } else {
        st = vlac_detector_init(mem, sizeof mem, &cfg, &det);
    }
    if (st != VLAC_OK) {
        fprintf(stderr, "%s: init failed: %s\n", path, vlac_status_message(st));
        return 1;
    }

    double score_in = 0;
    int score_defined = 0;
    float *z = NULL, *a = NULL, *p = NULL;
    size_t z_len = 0, a_len = 0, p_len = 0;
    VlacReport r;
    while (next_line(f)) {
        char kind = tok[0][0];
        if (kind == 's') {
            score_defined = strcmp(tok[1], "u") != 0;
            score_in = score_defined ? num(tok[1]) : 0.0;
        } else if (kind == 'z') {
            free(z), z = floats(&z_len);
        } else if (kind == 'a') {
            free(a), a = floats(&a_len);
        } else if (kind == 'p') {
            free(p), p = floats(&p_len);
        } else if (kind == 'r' || kind == 'x') {
            if (monitor_kind) {
                rec.p = p, rec.len = p_len;
                st = vlac_monitor_step(mon, z, z_len, a, a_len, &r);
            } else {
                st = vlac_detector_step(det, score_defined, score_in, &r);
            }
            if (kind == 'r') {
                if (st != VLAC_OK) {
                    fprintf(stderr, "%s step %ld: unexpected error: %s\n", path, step, vlac_status_message(st));
                    failures++;
                } else {
                    failures += !check_report(&r, monitor_kind ? 1e-9 : 1e-12, path, step);
                    reported++;
                }
            } else {
                VlacStatus expected = !strcmp(tok[1], "nonfinite_latent")   ? VLAC_ERR_NONFINITE_LATENT
                                      : !strcmp(tok[1], "nonfinite_action") ? VLAC_ERR_NONFINITE_ACTION
                                                                            : VLAC_ERR_SCORE;
                if (st != expected) {
                    fprintf(stderr, "%s step %ld: expected error %s, got %s\n", path, step, tok[1], vlac_status_message(st));
                    failures++;
                }
            }
            step++;
        } else if (kind == 'n') {
            failures += !check_norms(&r, path, step - 1);
            normed++;
        } else if (kind == 'g') {
            VlacGuidance g;
            size_t len;
            float *want_target = floats(&len);
            if (vlac_monitor_guidance(mon, &g) != VLAC_OK || g.len != len) {
                fprintf(stderr, "%s step %ld: no guidance\n", path, step - 1);
                failures++;
            } else {
                float scale = 0;
                for (size_t i = 0; i < len; i++) scale = fmaxf(scale, fabsf(want_target[i]));
                for (size_t i = 0; i < len; i++)
                    if (fabsf(g.target[i] - want_target[i]) > 1e-6f * scale) {
                        fprintf(stderr, "%s step %ld: target[%zu] %g vs %g\n", path, step - 1, i, g.target[i], want_target[i]);
                        failures++;
                        break;
                    }
                guided++;
            }
            free(want_target);
        }
    }
    if (step != steps) {
        fprintf(stderr, "%s: %ld steps read, header says %ld\n", path, step, steps);
        failures++;
    }
    free(z), free(a), free(p), free(storage);
    fclose(f);
    if (floor_key && normed != reported) {
        fprintf(stderr, "%s: %ld norms lines for %ld reports of a trace with a motion floor\n", path, normed, reported);
        failures++;
    }
    printf("%s %s: %ld steps, %ld guidance payloads, %ld norms\n", failures ? "FAIL" : "ok  ", path, step, guided,
           normed);
    return failures;
}

/* The motion floor through the C ABI: off (0) in both presets; NaN, infinite or negative is a config error;
 * 0 and a positive floor are accepted. Returns the number of rules broken. */
static int check_motion_floor_rules(void) {
    alignas(64) static unsigned char mem[1 << 16];
    VlacDetector *det;
    VlacConfig paper, reval;
    vlac_config_paper(&paper);
    vlac_config_reference_eval(&reval);
    int failures = (paper.motion_floor != 0.0) + (reval.motion_floor != 0.0);
    const struct {
        double floor;
        VlacStatus status;
    } cases[] = {{-1e-9, VLAC_ERR_CONFIG}, {NAN, VLAC_ERR_CONFIG}, {INFINITY, VLAC_ERR_CONFIG},
                 {1e101, VLAC_ERR_CONFIG}, {0.0, VLAC_OK}, {0.25, VLAC_OK}, {1e100, VLAC_OK}};
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        VlacConfig c = paper;
        c.motion_floor = cases[i].floor;
        VlacStatus st = vlac_detector_init(mem, sizeof mem, &c, &det);
        if (st != cases[i].status) {
            fprintf(stderr, "motion_floor %g: %s\n", cases[i].floor, vlac_status_message(st));
            failures++;
        }
    }
    if (!failures) printf("motion_floor rules hold\n");
    return failures;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s TRACE...\n", argv[0]);
        return 2;
    }
    int failures = check_motion_floor_rules();
    for (int i = 1; i < argc; i++) failures += replay(argv[i]);
    printf("%d traces, %s\n", argc - 1, failures ? "FAILED" : "all steps match");
    return failures ? 1 : 0;
}
