/* The paper scene's tick (kinematics, collision, events, delayed camera x1..x5 and the
 * lost-side memory) as a plain C loop over B envs, structure of arrays, float32.
 *
 * The reference of `benchmarks.throughput` (ratio_vs_c): the same model and the same
 * arithmetic as `sensorseg_jax.scenes.paper` / `sensorseg_jax.sensing.camera` (heading
 * cos / sin once per tick, turned by the degree 8 / 9 series in each substep), written
 * as one branch-free loop body that gcc / clang auto-vectorise at -O3 -march=native.
 * Built and loaded by `benchmarks/c_step/__init__.py` (ctypes); parity with the JAX
 * step in tests/test_c_step.py. Params arrive derived (dt, lag, decay factor, ...), in
 * the struct below, mirrored there as a ctypes.Structure.
 */
#include <math.h>
#include <stdint.h>

enum { RUNNING = 0, GOAL = 1, BALL_OUT = 2, ROBOT_OUT = 3, TIMEOUT = 4 };
#define MAX_PRIMS 16

typedef struct {
    float cmd_l[MAX_PRIMS], cmd_r[MAX_PRIMS];  /* wheel commands, m/s */
    float dt;            /* tick / substeps */
    float lag;           /* exp(-dt / motor_lag) */
    float decay;         /* ball_decay ** (dt / ball_decay_period) */
    float inv_wheel_base;
    float half_len, half_wid, radius, restitution;
    float half_field, half_goal_w, goal_h;
    float focal, half_img_w, half_img_h, cam_h, near;
    int32_t substeps, image_delay, trial_ticks, walls;
} Params;

typedef struct {  /* one array of B entries per field */
    float *rx, *ry, *theta, *wl, *wr, *bx, *by, *bvx, *bvy;
    float *x1, *x2, *x3, *x4, *x5;
    int32_t *vis_ball, *vis_goal, *side_ball, *side_goal, *event, *t;
} State;

static inline __attribute__((always_inline)) float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }
static inline __attribute__((always_inline)) float maxf(float a, float b) { return a > b ? a : b; }
static inline __attribute__((always_inline)) float minf(float a, float b) { return a < b ? a : b; }

static inline __attribute__((always_inline)) void rotate(float c, float s, float a, float *co, float *so) {
    float a2 = a * a;
    float ca = 1.0f - 0.5f * a2 * (1.0f - a2 / 12.0f * (1.0f - a2 / 30.0f * (1.0f - a2 / 56.0f)));
    float sa = a * (1.0f - a2 / 6.0f * (1.0f - a2 / 20.0f * (1.0f - a2 / 42.0f * (1.0f - a2 / 72.0f))));
    *co = c * ca - s * sa;
    *so = s * ca + c * sa;
}

static inline __attribute__((always_inline)) void heading(float theta, float *co, float *so) {
    const float half_pi = 1.57079632679489662f;
    float q = nearbyintf(theta * (2.0f / 3.14159265358979324f));
    float c, s;
    rotate(1.0f, 0.0f, theta - q * half_pi, &c, &s);
    int qi = ((int)q) & 3;   /* quadrant: (c, s) turned by qi quarter turns */
    float a = (qi & 1) ? s : c, b = (qi & 1) ? c : s;
    *co = ((qi == 1) | (qi == 2)) ? -a : a;
    *so = (qi & 2) ? -b : b;
}

/* Elastic bounce of the ball off the moving rectangle; the ball is pushed out of it. */
static inline __attribute__((always_inline)) void collide(const Params *p, float rx, float ry, float c, float s, float v, float om,
                           float *bx, float *by, float *vx, float *vy) {
    float hx = p->half_len, hy = p->half_wid, r = p->radius;
    float dx0 = *bx - rx, dy0 = *by - ry;
    float lx = c * dx0 + s * dy0, ly = -s * dx0 + c * dy0;
    float cx = clampf(lx, -hx, hx), cy = clampf(ly, -hy, hy);
    float dx = lx - cx, dy = ly - cy;
    float dist = sqrtf(dx * dx + dy * dy);
    int inside = dist < 1e-9f;
    int through_x = (hx - fabsf(lx)) < (hy - fabsf(ly));
    float sx = lx < 0 ? -1.0f : 1.0f, sy = ly < 0 ? -1.0f : 1.0f;
    float safe = inside ? 1.0f : dist;
    float nx = inside ? (through_x ? sx : 0.0f) : dx / safe;
    float ny = inside ? (through_x ? 0.0f : sy) : dy / safe;
    float px = (inside & through_x) ? sx * hx : cx;
    float py = (inside & !through_x) ? sy * hy : cy;
    float nwx = c * nx - s * ny, nwy = s * nx + c * ny;
    float awx = c * px - s * py, awy = s * px + c * py;
    float vpx = v * c - om * awy, vpy = v * s + om * awx;
    float approach = (*vx - vpx) * nwx + (*vy - vpy) * nwy;
    int touching = inside | dist < r;
    int hit = touching & approach < 0;
    float push = (1.0f + p->restitution) * approach;
    float nvx = hit ? *vx - push * nwx : *vx, nvy = hit ? *vy - push * nwy : *vy;
    float nbx = touching ? rx + awx + r * nwx : *bx, nby = touching ? ry + awy + r * nwy : *by;
    *vx = nvx; *vy = nvy; *bx = nbx; *by = nby;
}

static inline __attribute__((always_inline)) void walls(const Params *p, float *rx, float *ry, float *bx, float *by, float *vx, float *vy) {
    float lim = p->half_field - p->radius;
    float x = *bx, y = *by, ux = *vx, uy = *vy;
    ux = x > lim ? -fabsf(ux) : (x < -lim ? fabsf(ux) : ux);
    x = x > lim ? 2 * lim - x : (x < -lim ? -2 * lim - x : x);
    int top = (y > lim) & (fabsf(x) >= p->half_goal_w);
    uy = top ? -fabsf(uy) : (y < -lim ? fabsf(uy) : uy);
    y = top ? 2 * lim - y : (y < -lim ? -2 * lim - y : y);
    float room = p->half_field - p->half_wid;
    *rx = clampf(*rx, -room, room); *ry = clampf(*ry, -room, room);
    *bx = x; *by = y; *vx = ux; *vy = uy;
}

/* Liang-Barsky step: keep the part of [lo, hi] where g0 + t (g1 - g0) >= 0. */
static inline __attribute__((always_inline)) void clip_interval(float g0, float g1, float *lo, float *hi) {
    float denom = g0 - g1;
    float cross = g0 / (denom == 0 ? 1.0f : denom);
    float l = *lo, h = *hi;
    l = (g0 < 0 & g1 >= 0) ? maxf(l, cross) : l;
    h = (g0 >= 0 & g1 < 0) ? minf(h, cross) : h;
    int empty = g0 < 0 & g1 < 0;
    *lo = empty ? 1.0f : l;
    *hi = empty ? 0.0f : h;
}

static inline __attribute__((always_inline)) void camera(const Params *p, float rx, float ry, float c, float s, float bx, float by,
                          float *x, int32_t *vis, float *lat_out) {
    float f = p->focal, hw = p->half_img_w, hh = p->half_img_h, near = p->near;
    /* ball */
    float dx = bx - rx, dy = by - ry;
    float lat = dx * s - dy * c, dep = dx * c + dy * s;
    float safe = maxf(dep, near);
    float u = f * lat / safe, vv = f * (p->radius - p->cam_h) / safe, r_px = f * p->radius / safe;
    int bvis = dep > near & fabsf(u) - r_px < hw & fabsf(vv) - r_px < hh;
    /* goal: the segment between the posts, clipped to the horizontal frustum */
    float yl = p->half_field, k = hw / f;
    float ax = -p->half_goal_w - rx, bxp = p->half_goal_w - rx, ay = yl - ry;
    float lat0 = ax * s - ay * c, dep0 = ax * c + ay * s;
    float lat1 = bxp * s - ay * c, dep1 = bxp * c + ay * s;
    float lo = 0.0f, hi = 1.0f;
    clip_interval(k * dep0 - lat0, k * dep1 - lat1, &lo, &hi);
    clip_interval(k * dep0 + lat0, k * dep1 + lat1, &lo, &hi);
    clip_interval(dep0 - near, dep1 - near, &lo, &hi);
    int gvis = hi - lo > 1e-6f;
    float el0 = lat0 + lo * (lat1 - lat0), el1 = lat0 + hi * (lat1 - lat0);
    float ed0 = maxf(dep0 + lo * (dep1 - dep0), near), ed1 = maxf(dep0 + hi * (dep1 - dep0), near);
    float u0 = clampf(f * el0 / ed0, -hw, hw), u1 = clampf(f * el1 / ed1, -hw, hw);
    float top_k = f * (p->goal_h - p->cam_h), bot_k = f * (0.0f - p->cam_h);
    float h0 = clampf(top_k / ed0, -hh, hh) - clampf(bot_k / ed0, -hh, hh);
    float h1 = clampf(top_k / ed1, -hh, hh) - clampf(bot_k / ed1, -hh, hh);
    int left_first = u0 <= u1;
    float hl = left_first ? h0 : h1, hr = left_first ? h1 : h0;
    float x3 = 0.5f * (hl + hr), x4 = 0.5f * (u0 + u1);
    float x5 = (hl - hr) / (x3 > 0 ? x3 : 1.0f);
    float centre_lat = (0.0f - rx) * s - ay * c;
    x[0] = bvis ? 2.0f * r_px : 0.0f;
    x[1] = bvis ? u : 0.0f;
    x[2] = gvis ? x3 : 0.0f;
    x[3] = gvis ? x4 : 0.0f;
    x[4] = gvis ? x5 : 0.0f;
    vis[0] = bvis; vis[1] = gvis;
    lat_out[0] = lat; lat_out[1] = centre_lat;
}

/* One substep of the kinematics and the bounce, on the env's locals. */
static inline __attribute__((always_inline)) void substep(
        const Params *p, int use_walls, float cl, float cr, float *rx_, float *ry_, float *th_, float *wl_,
        float *wr_, float *c_, float *s_, float *bx_, float *by_, float *vx_, float *vy_) {
    const float pi = 3.14159265358979324f, dt = p->dt;
    float rx = *rx_, ry = *ry_, th = *th_, wl = *wl_, wr = *wr_, c = *c_, s = *s_;
    float bx = *bx_, by = *by_, vx = *vx_, vy = *vy_;

    wl = cl + (wl - cl) * p->lag;
    wr = cr + (wr - cr) * p->lag;
    float v = 0.5f * (wl + wr), om = (wr - wl) * p->inv_wheel_base;
    float half_turn = 0.5f * om * dt, cm, sm;
    rotate(c, s, half_turn, &cm, &sm);
    rx += v * dt * cm;
    ry += v * dt * sm;
    rotate(cm, sm, half_turn, &c, &s);
    th += om * dt;
    th = th > pi ? th - 2 * pi : (th < -pi ? th + 2 * pi : th);
    bx += vx * dt;
    by += vy * dt;
    vx *= p->decay;
    vy *= p->decay;
    collide(p, rx, ry, c, s, v, om, &bx, &by, &vx, &vy);
    if (use_walls) walls(p, &rx, &ry, &bx, &by, &vx, &vy);
        *rx_ = rx; *ry_ = ry; *th_ = th; *wl_ = wl; *wr_ = wr; *c_ = c; *s_ = s;
    *bx_ = bx; *by_ = by; *vx_ = vx; *vy_ = vy;
}

/* One tick of n envs in place; prim: n primitive indices. SUB / WALLS constant per instance. */
static inline __attribute__((always_inline)) void tick_impl(int64_t n, const Params *pp, const int32_t *restrict prim,
                                                           const State *st, const int substeps, const int use_walls) {
    const Params P = *pp, *p = &P;   /* a local copy: no aliasing with the state arrays */
    float *restrict S_rx = st->rx;
    float *restrict S_ry = st->ry;
    float *restrict S_theta = st->theta;
    float *restrict S_wl = st->wl;
    float *restrict S_wr = st->wr;
    float *restrict S_bx = st->bx;
    float *restrict S_by = st->by;
    float *restrict S_bvx = st->bvx;
    float *restrict S_bvy = st->bvy;
    float *restrict S_x1 = st->x1;
    float *restrict S_x2 = st->x2;
    float *restrict S_x3 = st->x3;
    float *restrict S_x4 = st->x4;
    float *restrict S_x5 = st->x5;
    int32_t *restrict S_vis_ball = st->vis_ball;
    int32_t *restrict S_vis_goal = st->vis_goal;
    int32_t *restrict S_side_ball = st->side_ball;
    int32_t *restrict S_side_goal = st->side_goal;
    int32_t *restrict S_event = st->event;
    int32_t *restrict S_t = st->t;
#pragma GCC ivdep
    for (int64_t i = 0; i < n; i++) {  /* envs are independent */
    const float pi = 3.14159265358979324f, dt = p->dt;
    float rx = S_rx[i], ry = S_ry[i], th = S_theta[i], wl = S_wl[i], wr = S_wr[i];
    float bx = S_bx[i], by = S_by[i], vx = S_bvx[i], vy = S_bvy[i];
    float rx0 = rx, ry0 = ry, bx0 = bx, by0 = by;
    const float rx_in = rx, ry_in = ry, theta_in = th, wl_in = wl, wr_in = wr, bx_in = bx, by_in = by;
    const float bvx_in = vx, bvy_in = vy;
    const float x1_in = S_x1[i], x2_in = S_x2[i], x3_in = S_x3[i], x4_in = S_x4[i], x5_in = S_x5[i];
    const int32_t vis_ball_in = S_vis_ball[i], vis_goal_in = S_vis_goal[i];
    const int32_t sb0 = S_side_ball[i], sg0 = S_side_goal[i], side_ball_in = sb0, side_goal_in = sg0;
    const int32_t ev0 = S_event[i], event_in = ev0, t_in = S_t[i];
    float cl = p->cmd_l[prim[i]], cr = p->cmd_r[prim[i]];
    float c0, s0;
    heading(th, &c0, &s0);
    float c = c0, s = s0;
    /* substeps: straight-line code for 1 and 2 (the loop body must stay a single block to vectorise) */
    if (substeps <= 2) {
        substep(p, use_walls, cl, cr, &rx, &ry, &th, &wl, &wr, &c, &s, &bx, &by, &vx, &vy);
        if (substeps == 2) substep(p, use_walls, cl, cr, &rx, &ry, &th, &wl, &wr, &c, &s, &bx, &by, &vx, &vy);
    } else {
        for (int k = 0; k < substeps; k++) substep(p, use_walls, cl, cr, &rx, &ry, &th, &wl, &wr, &c, &s, &bx, &by, &vx, &vy);
    }
    /* events */
    float half = p->half_field;
    float dyb = by - by0;
    float frac = clampf((half - by0) / (by != by0 ? dyb : 1.0f), 0.0f, 1.0f);
    float x_cross = bx0 + frac * (bx - bx0);
    int goal = by > half & fabsf(x_cross) < p->half_goal_w;
    int ball_out = fabsf(bx) > half | fabsf(by) > half;
    int robot_out = fabsf(rx) > half | fabsf(ry) > half;
    int ev = goal ? GOAL : (ball_out ? BALL_OUT : (robot_out ? ROBOT_OUT : RUNNING));
    int32_t t = t_in + 1;
    ev = (ev == RUNNING & t >= p->trial_ticks) ? TIMEOUT : ev;
    /* camera: the pose before the step with one tick of delay */
    int d = p->image_delay > 0;
    float x[5], lat[2];
    int32_t vis[2];
    camera(p, d ? rx0 : rx, d ? ry0 : ry, d ? c0 : c, d ? s0 : s, d ? bx0 : bx, d ? by0 : by, x, vis, lat);
    int32_t sb = vis[0] ? (x[1] < 0 ? -1 : 1) : sb0;
    int32_t sg = vis[1] ? (x[3] < 0 ? -1 : 1) : sg0;
    /* terminal states are absorbing: computed like the others, then a select (as in JAX) */
    int done = ev0 != RUNNING;
#define KEEP(field, value) S_##field[i] = done ? field##_in : (value)
    KEEP(rx, rx); KEEP(ry, ry); KEEP(theta, th); KEEP(wl, wl); KEEP(wr, wr);
    KEEP(bx, bx); KEEP(by, by); KEEP(bvx, vx); KEEP(bvy, vy);
    KEEP(x1, x[0]); KEEP(x2, x[1]); KEEP(x3, x[2]); KEEP(x4, x[3]); KEEP(x5, x[4]);
    KEEP(vis_ball, vis[0]); KEEP(vis_goal, vis[1]); KEEP(side_ball, sb); KEEP(side_goal, sg);
    KEEP(event, ev); KEEP(t, t);
#undef KEEP
    }
}

static void tick_2_open(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, 2, 0); }
static void tick_2_walls(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, 2, 1); }
static void tick_1_open(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, 1, 0); }
static void tick_1_walls(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, 1, 1); }
static void tick_n_open(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, p->substeps, 0); }
static void tick_n_walls(int64_t n, const Params *p, const int32_t *prim, const State *st) { tick_impl(n, p, prim, st, p->substeps, 1); }

/* `ticks` ticks; prims: ticks x n (row k = the primitives of tick k). */
void run_ticks(int64_t n, int64_t ticks, const Params *p, const int32_t *prims, const State *st) {
    void (*tick)(int64_t, const Params *, const int32_t *, const State *) =
        p->substeps == 2 ? (p->walls ? tick_2_walls : tick_2_open)
        : p->substeps == 1 ? (p->walls ? tick_1_walls : tick_1_open)
        : (p->walls ? tick_n_walls : tick_n_open);
    for (int64_t k = 0; k < ticks; k++) tick(n, p, prims + k * n, st);
}
