/* rig.vision._refine: rig.vision._blobs.refine_blobs in C, the per-frame marker refinement of the tracked path.
 *
 * For each request ((x0, y0, x1, y1), near) it computes, from the window's pixels only (the image may be a
 * full-size buffer of which only the windows were decoded), what the Python path computes with ~25 OpenCV and
 * numpy calls: the HSV mask, its 8-connected components, the one nearest `near` (else the first of the largest),
 * the size and shape checks, the support / ring / hole / core masks, the chroma of each pixel, the levels (ring
 * median, core mean), the weight and its moments. The Python path (refine_blobs_py) is the spec; this must equal
 * it: the same None results, component, diameter, aspect and highlight count, and the floats within 1e-9. They
 * are bit-identical wherever OpenCV's arithmetic is reproduced here, which is everywhere but one place:
 *
 *  - cvtColor BGR2HSV on 8 bits: OpenCV's fixed-point code (hsv_shift = 12 division tables), then inRange.
 *  - connectedComponentsWithStats, 8-connected: OpenCV numbers the components in the order of their first 2x2
 *    block (blocks in raster order), i.e. by (top row pair, leftmost column within it); two components cannot
 *    share a block, so the order is strict. Centroids: integer sums / area.
 *  - cv2.transform of float32 BGR by a 1x3 matrix: ((m0*b + m1*g) + m2*r) + 0 in float; OpenCV's AVX2 build
 *    (used on a CPU with AVX2 and FMA) lets the compiler fuse it into fma(m2, r, fma(m0, b, m1*g)) + 0.
 *  - the ring median: the middle value, or the two middle values averaged in float32 (numpy's arithmetic).
 *  - cv2.mean with a mask: a double sum in raster order, times 1/n.
 *  - cv2.subtract(float32, scalar, mask), np.maximum(float32, contrast): float32 arithmetic.
 *  - cv2.moments: the 32x32-tile sums of OpenCV's own code. With IPP (the pip wheels) OpenCV computes float
 *    moments in IPP instead: the raw moments agree (they are exact sums here) but IPP's central moments round
 *    their own way, so cov_px2 differs in its last bits (up to 8e-14 px^2 seen).
 *
 * Compiled without fast-math and with -ffp-contract=off (setup.py): no operation is fused unless written so.
 * The GIL is released while the windows are computed.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

/* ---- HSV (OpenCV's RGB2HSV_b, hrange 180) ------------------------------------------------------------------ */
#define HSV_SHIFT 12
static int sdiv_table[256], hdiv_table[256];

static void init_tables(void) {
    sdiv_table[0] = hdiv_table[0] = 0;
    for (int i = 1; i < 256; i++) {         /* saturate_cast<int>(double): round to nearest (no ties occur) */
        sdiv_table[i] = (int)lrint((255 << HSV_SHIFT) / (1.0 * i));
        hdiv_table[i] = (int)lrint((180 << HSV_SHIFT) / (6.0 * i));
    }
}

/* h (0..179), s, v of one BGR pixel, in steps (the mask stops at the first that fails) */
static inline int hsv_v(int b, int g, int r, int *vmin) {
    int v = b;
    *vmin = b;
    if (g > v) v = g;
    if (r > v) v = r;
    if (g < *vmin) *vmin = g;
    if (r < *vmin) *vmin = r;
    return v;
}

static inline int hsv_s(int v, int diff) {
    return (diff * sdiv_table[v] + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
}

static inline int hsv_h(int b, int g, int r, int v, int diff) {
    int vr = v == r ? -1 : 0, vg = v == g ? -1 : 0;
    int h = (vr & (g - b)) + (~vr & ((vg & (b - r + 2 * diff)) + (~vg & (r - g + 4 * diff))));
    h = (h * hdiv_table[diff] + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;   /* arithmetic shift, as OpenCV's */
    return h + (h < 0 ? 180 : 0);                        /* 0..179: saturate_cast<uchar> changes nothing */
}

typedef struct { int lo[3], hi[3]; } hsv_range;      /* inRange bounds on (h, s, v) */

static inline int hsv_in_range(int b, int g, int r, const hsv_range *q) {
    int vmin, v = hsv_v(b, g, r, &vmin);
    if (v < q->lo[2] || v > q->hi[2])
        return 0;
    int s = hsv_s(v, v - vmin);
    if (s < q->lo[1] || s > q->hi[1])
        return 0;
    int h = hsv_h(b, g, r, v, v - vmin);
    return h >= q->lo[0] && h <= q->hi[0];
}

/* ---- chroma (cv2.transform) ------------------------------------------------------------------------------- */
static int use_fma;      /* the CPU runs OpenCV's AVX2 code, whose compiler contracted the sum into FMAs */

typedef struct { float m0, m1, m2; } axis3;

/* c of w x h pixels (BGR bytes, rows `stride` bytes apart) into out (rows `out_stride` floats apart) */
#define CHROMA_ROWS(NAME, ATTR, EXPR)                                                                          \
    ATTR static void NAME(const unsigned char *px, Py_ssize_t stride, int w, int h, axis3 a, float *out,     \
                          Py_ssize_t out_stride) {                                                            \
        for (int y = 0; y < h; y++, px += stride, out += out_stride)                                          \
            for (int x = 0; x < w; x++) {                                                                     \
                float b = px[3 * x], g = px[3 * x + 1], r = px[3 * x + 2];                                    \
                out[x] = (EXPR) + 0.0f;                                                                       \
            }                                                                                                 \
    }
CHROMA_ROWS(chroma_plain, , (a.m0 * b + a.m1 * g) + a.m2 * r)
#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#define HAVE_FMA_PATH 1
CHROMA_ROWS(chroma_fused, __attribute__((target("fma"))), __builtin_fmaf(a.m2, r, __builtin_fmaf(a.m0, b, a.m1 * g)))
#endif

static void chroma_rows(const unsigned char *px, Py_ssize_t stride, int w, int h, axis3 a, float *out,
                        Py_ssize_t out_stride) {
#ifdef HAVE_FMA_PATH
    if (use_fma) {
        chroma_fused(px, stride, w, h, a, out, out_stride);
        return;
    }
#endif
    chroma_plain(px, stride, w, h, a, out, out_stride);
}

/* ---- one window ------------------------------------------------------------------------------------------ */
typedef struct {
    hsv_range hsv;
    double min_d, max_d, max_aspect, min_fill;
    axis3 axis;
} params;

typedef struct {
    /* in */
    Py_ssize_t x0, y0;               /* the request's corner: the results' offset */
    Py_ssize_t xs, ys, w, h;         /* the window inside the image, as numpy slices it */
    int has_near;
    double nx, ny;
    /* out */
    int found;
    double x, y, diameter, aspect, contrast, area, cov[3];
    Py_ssize_t n_hl;
} window;

typedef struct {                     /* a provisional label's pixels, then (merged) a component's */
    int minx, maxx, miny, maxy, key; /* key: (row pair, column) of the first pixel in OpenCV's order */
    int area;
    long long sx, sy;
} component;

/* Scratch memory, one buffer a thread, kept between calls (cache-warm, no page faults); larger needs are
 * allocated for the call. */
#define SCRATCH_KEEP (1 << 20)
static _Thread_local unsigned char *scratch_buf;
static _Thread_local size_t scratch_size;

static unsigned char *scratch_get(size_t size) {
    if (size <= scratch_size)
        return scratch_buf;
    if (size > SCRATCH_KEEP)
        return malloc(size);
    free(scratch_buf);
    scratch_buf = malloc(SCRATCH_KEEP);
    scratch_size = scratch_buf ? SCRATCH_KEEP : 0;
    return scratch_buf;
}

static void scratch_put(unsigned char *p) {
    if (p != scratch_buf)
        free(p);
}

#define ALIGN_UP(n) (((n) + 63) & ~(size_t)63)

/* the k-th smallest of a[0..n) (a is reordered: a[i < k] <= a[k]) */
static float kth_smallest(float *a, Py_ssize_t n, Py_ssize_t k) {
    Py_ssize_t lo = 0, hi = n - 1;
    while (lo < hi) {
        float pivot = a[lo + (hi - lo) / 2];
        Py_ssize_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) i++;
            while (a[j] > pivot) j--;
            if (i <= j) {
                float t = a[i]; a[i] = a[j]; a[j] = t;
                i++; j--;
            }
        }
        if (k <= j) hi = j;
        else if (k >= i) lo = i;
        else break;
    }
    return a[k];
}

/* median() of _blobs.py on float32 values: the middle one, or the two middle ones averaged in float32 */
static float median_f32(float *a, Py_ssize_t n) {
    Py_ssize_t k = n / 2;
    float hi = kth_smallest(a, n, k);
    if (n % 2)
        return hi;
    float lo = a[0];
    for (Py_ssize_t i = 1; i < k; i++)
        if (a[i] > lo) lo = a[i];
    float s = lo + hi;
    return s / 2.0f;
}

/* 3x3 dilation (op |) or erosion (op &) of an n-pixel mask `w` a row whose first and last rows and columns are 0
 * and stay 0: the masks here are 0 within 1 px of the region's edge, which is outside every mask of the Python
 * path (OpenCV's border values are the neutral ones, so they never matter). */
#define MORPH3(NAME, OP)                                                                                       \
    static void NAME(const unsigned char *src, unsigned char *dst, unsigned char *tmp, size_t n, size_t w) {  \
        tmp[0] = src[0], tmp[n - 1] = src[n - 1];                                                             \
        for (size_t i = 1; i < n - 1; i++)                                                                    \
            tmp[i] = src[i - 1] OP src[i] OP src[i + 1];                                                      \
        memset(dst, 0, w), memset(dst + n - w, 0, w);                                                         \
        for (size_t i = w; i < n - w; i++)                                                                    \
            dst[i] = tmp[i - w] OP tmp[i] OP tmp[i + w];                                                      \
    }
MORPH3(dilate3, |)
MORPH3(erode3, &)

static inline int find_root(int *parent, int l) {
    while (parent[l] != l) {
        parent[l] = parent[parent[l]];
        l = parent[l];
    }
    return l;
}

static inline int unite(int *parent, int a, int b) {    /* the smaller root wins: parent[l] <= l */
    a = find_root(parent, a), b = find_root(parent, b);
    if (a < b) { parent[b] = a; return a; }
    parent[a] = b;
    return b;
}

typedef struct { int key, label; } keyed;

static int by_key(const void *a, const void *b) {
    int ka = ((const keyed *)a)->key, kb = ((const keyed *)b)->key;
    return (ka > kb) - (ka < kb);
}

/* The Python path on one window (win->found: a blob). 0, or -1 when out of memory. */
static int refine_window(const unsigned char *image, Py_ssize_t row_stride, const params *p, window *win) {
    const int W = (int)win->w, H = (int)win->h;
    const size_t n = (size_t)W * H;
    const unsigned char *roi = image + win->ys * row_stride + win->xs * 3;
    win->found = 0;
    if (n > INT32_MAX / 8)          /* int labels, keys and indices */
        return -1;

    /* Provisional labels: at most one starts in each 2x2 block (its pixels are 8-neighbours). Region masks
     * (below): the component's box, 3 px around it, and a 1-px border of zeros; at most the window and 2 px
     * more each way. */
    const size_t nl = (size_t)((W + 1) / 2) * ((H + 1) / 2) + 1, pn = (size_t)(W + 2) * (H + 2);
    const size_t size = ALIGN_UP(n * sizeof(int)) + ALIGN_UP(nl * sizeof(int)) + ALIGN_UP(nl * sizeof(keyed))
                        + ALIGN_UP(nl * sizeof(component)) + 3 * ALIGN_UP(pn * sizeof(float))
                        + ALIGN_UP(pn * sizeof(int)) + 11 * ALIGN_UP(pn);
    unsigned char *mem = scratch_get(size), *m = mem;
    if (!mem) return -1;
#define CARVE(type, count) (type *)(m += ALIGN_UP((count) * sizeof(type)), m - ALIGN_UP((count) * sizeof(type)))
    int *lab = CARVE(int, n), *parent = CARVE(int, nl);
    keyed *order = CARVE(keyed, nl);
    component *st = CARVE(component, nl);

    /* The mask's 8-connected components: provisional labels in raster order (a union-find, the smaller root
     * winning), each gathering its pixels' box, area, sums and OpenCV's order key on the way. */
    int nprov = 0;
    parent[0] = 0;
    for (int y = 0; y < H; y++) {
        const unsigned char *px = roi + y * row_stride;
        int *row = lab + (size_t)y * W, *up = row - W;
        for (int x = 0; x < W; x++) {
            if (!hsv_in_range(px[3 * x], px[3 * x + 1], px[3 * x + 2], &p->hsv)) {
                row[x] = 0;
                continue;
            }
            /* up touches the other three neighbours: when set, they are already its component */
            int l, u = y ? up[x] : 0;
            if (u)
                l = u;
            else {
                int a = x ? (row[x - 1] ? row[x - 1] : (y ? up[x - 1] : 0)) : 0;
                int b = y && x + 1 < W ? up[x + 1] : 0;
                if (a && b) l = unite(parent, a, b);
                else if (a | b) l = a | b;
                else {
                    l = ++nprov;
                    parent[l] = l;
                    st[l] = (component){x, x, y, y, (y >> 1) * W + x, 0, 0, 0};
                }
            }
            row[x] = l;
            component *c = st + l;
            if (x < c->minx) c->minx = x;
            if (x > c->maxx) c->maxx = x;
            c->maxy = y;
            int key = (y >> 1) * W + x;
            if (key < c->key) c->key = key;
            c->area++;
            c->sx += x;
            c->sy += y;
        }
    }
    if (!nprov) goto none;
    /* merge each label into its parent, children first (parent < child) */
    for (int l = nprov; l > 1; l--) {
        int q = parent[l];
        if (q == l) continue;
        component *c = st + q, *d = st + l;
        if (d->minx < c->minx) c->minx = d->minx;
        if (d->maxx > c->maxx) c->maxx = d->maxx;
        if (d->miny < c->miny) c->miny = d->miny;
        if (d->maxy > c->maxy) c->maxy = d->maxy;
        if (d->key < c->key) c->key = d->key;
        c->area += d->area;
        c->sx += d->sx;
        c->sy += d->sy;
    }
    /* OpenCV's numbering: by the first 2x2 block, the blocks of each row pair left to right, i.e. by the key
     * (two components cannot share a block: no two keys are equal) */
    int ncomp = 0;
    for (int l = 1; l <= nprov; l++) {
        parent[l] = parent[parent[l]];             /* its root (parent[l] < l is already one) */
        if (parent[l] == l) order[ncomp++] = (keyed){st[l].key, l};
    }
    if (ncomp > 1)
        qsort(order, ncomp, sizeof(keyed), by_key);

    /* the component: the only one, the nearest `near` (first of the nearest), else the first of the largest */
    int k = 0;
    if (ncomp > 1 && win->has_near) {
        double best = 0;
        for (int i = 0; i < ncomp; i++) {
            const component *c = st + order[i].label;
            double a = (double)c->area;
            double d = hypot((double)c->sx / a + (double)win->x0 - win->nx,
                             (double)c->sy / a + (double)win->y0 - win->ny);
            if (isnan(d)) { k = i; break; }         /* np.argmin: the first NaN */
            if (i == 0 || d < best) { best = d; k = i; }
        }
    } else {
        for (int i = 1; i < ncomp; i++)
            if (st[order[i].label].area > st[order[k].label].area) k = i;
    }
    const int label = order[k].label;
    const component c = st[label];
    const int bx = c.minx, by = c.miny, bw = c.maxx - c.minx + 1, bh = c.maxy - c.miny + 1;
    const int longer = bw > bh ? bw : bh, shorter = bw < bh ? bw : bh;
    const double diameter = 0.5 * (double)(bw + bh);
    const double aspect = (double)longer / (double)(shorter > 1 ? shorter : 1);
    const double fill = (double)c.area / (M_PI / 4 * (double)bw * (double)bh);
    if (!(p->min_d <= diameter && diameter <= p->max_d) || aspect > p->max_aspect || fill < p->min_fill
            || bx < 3 || by < 3 || bx + bw > W - 3 || by + bh > H - 3)
        goto none;

    /* The region: the box, 3 px around it (in the window: the edge check) and a 1-px border of zeros, PW x PH
     * from window pixel (PX, PY). It holds the support (1 px around), the ring (2-3 px), the holes and their
     * surroundings (inside the box): outside it every mask of the Python path is 0. */
    const int PX = bx - 4, PY = by - 4, PW = bw + 8, PH = bh + 8;
    const size_t rn = (size_t)PW * PH;
    float *chroma = CARVE(float, rn), *wgt = CARVE(float, rn), *ringv = CARVE(float, rn);
    int *stack = CARVE(int, rn);
    unsigned char *comp = CARVE(unsigned char, rn), *support = CARVE(unsigned char, rn),
                  *outer = CARVE(unsigned char, rn), *tmp = CARVE(unsigned char, rn),
                  *tmp2 = CARVE(unsigned char, rn), *outside = CARVE(unsigned char, rn),
                  *filled = CARVE(unsigned char, rn), *holes = CARVE(unsigned char, rn),
                  *spot = CARVE(unsigned char, rn), *core = CARVE(unsigned char, rn),
                  *eroded = CARVE(unsigned char, rn);
#undef CARVE
    memset(comp, 0, rn);
    for (int y = 0; y < bh; y++) {
        const int *row = lab + (size_t)(by + y) * W + bx;
        unsigned char *out = comp + (size_t)(y + 4) * PW + 4;
        for (int x = 0; x < bw; x++)
            out[x] = parent[row[x]] == label;      /* parent[0] = 0: the background is no component */
    }
    dilate3(comp, support, tmp, rn, PW);                 /* every partly covered pixel */
    dilate3(support, tmp2, tmp, rn, PW);
    dilate3(tmp2, outer, tmp, rn, PW);                   /* the ring: outer - support */

    /* the outside: 8-connected to the box's edge through pixels not of the component (the flood fill of the
     * Python path from the window's corner reaches the box's edge around it); what it leaves are holes */
    memset(outside, 1, rn);
    size_t top = 0;
    for (int y = 0; y < bh; y++)
        for (int x = 0; x < bw; x++) {
            size_t i = (size_t)(y + 4) * PW + x + 4;
            int edge = y == 0 || y == bh - 1 || x == 0 || x == bw - 1;
            outside[i] = edge && !comp[i];
            if (outside[i]) stack[top++] = (int)i;
        }
    while (top) {
        const size_t i = stack[--top];
        const size_t nb[8] = {i - PW - 1, i - PW, i - PW + 1, i - 1, i + 1, i + PW - 1, i + PW, i + PW + 1};
        for (int j = 0; j < 8; j++)
            if (!outside[nb[j]] && !comp[nb[j]]) {      /* outside the box: already outside */
                outside[nb[j]] = 1;
                stack[top++] = (int)nb[j];
            }
    }
    size_t nholes = 0;
    for (size_t i = 0; i < rn; i++) {
        filled[i] = !outside[i];
        holes[i] = filled[i] & !comp[i];
        nholes += holes[i];
    }
    erode3(comp, core, tmp, rn, PW);
    Py_ssize_t n_hl = 0;
    if (nholes) {      /* spot: the holes, and the filled marker's interior within 2 px of them; not core */
        dilate3(holes, tmp2, tmp, rn, PW);
        dilate3(tmp2, spot, tmp, rn, PW);
        erode3(filled, eroded, tmp, rn, PW);
        for (size_t i = 0; i < rn; i++) {
            spot[i] = (spot[i] & eroded[i]) | holes[i];
            n_hl += spot[i];
            core[i] &= !spot[i];
        }
    } else
        memset(spot, 0, rn);
    size_t ncore = 0;
    for (size_t i = 0; i < rn; i++) ncore += core[i];
    if (!ncore) memcpy(core, comp, rn);

    /* levels: the ring's median, the core's mean chroma (a double sum in raster order, times 1/n) */
    const int RX = PX + 1, RY = PY + 1, RW = PW - 2, RH = PH - 2;     /* the region without its border */
    chroma_rows(roi + (size_t)RY * row_stride + (size_t)RX * 3, row_stride, RW, RH, p->axis, chroma + PW + 1, PW);
    Py_ssize_t nring = 0;
    double sum = 0.0;
    ncore = 0;
    for (int y = 1; y < PH - 1; y++)
        for (size_t i = (size_t)y * PW + 1; i < (size_t)y * PW + PW - 1; i++) {
            if (outer[i] && !support[i]) ringv[nring++] = chroma[i];
            if (core[i]) { sum += (double)chroma[i]; ncore++; }
        }
    const float c_bg = median_f32(ringv, nring);
    const double c_fg = sum * (1.0 / (double)ncore);
    const double contrast = c_fg - (double)c_bg;
    if (contrast <= 1e-3)
        goto none;

    /* the weight: (c - c_bg) on the support, 0 elsewhere; on the highlight at least the contrast */
    const float contrast_f = (float)contrast;
    for (int y = 3; y < PH - 3; y++)          /* the support's box (below) */
        for (size_t i = (size_t)y * PW + 3; i < (size_t)y * PW + PW - 3; i++) {
            float v = support[i] ? chroma[i] - c_bg : 0.0f;
            if (spot[i] && v < contrast_f) v = contrast_f;
            wgt[i] = v;
        }

    /* moments: OpenCV's sums over the 32x32 tiles of the window, each from its own origin, row by row. The
     * weight is 0 but on the support and the holes, within 1 px of the box (SX, SY, SW, SH): the pixels, rows
     * and tiles outside add nothing. */
    const int SX = bx - 1, SY = by - 1, SW = bw + 2, SH = bh + 2;
    double m00 = 0, m10 = 0, m01 = 0, m20 = 0, m11 = 0, m02 = 0;
    for (int ty = SY / 32 * 32; ty < SY + SH; ty += 32)
        for (int tx = SX / 32 * 32; tx < SX + SW; tx += 32) {
            double mom[6] = {0, 0, 0, 0, 0, 0};
            const int ya = ty > SY ? ty : SY, yb = ty + 32 < SY + SH ? ty + 32 : SY + SH;
            const int xa = tx > SX ? tx : SX, xb = tx + 32 < SX + SW ? tx + 32 : SX + SW;
            for (int Y = ya; Y < yb; Y++) {
                const float *row = wgt + (size_t)(Y - PY) * PW - PX;
                const int y = Y - ty;
                double x0 = 0, x1 = 0, x2 = 0;
                for (int X = xa; X < xb; X++) {
                    const int x = X - tx;
                    double px = row[X], xp = x * px, xxp;
                    x0 += px;
                    x1 += xp;
                    xxp = xp * x;
                    x2 += xxp;
                }
                double py = y * x0, sy = y * y;
                mom[5] += x0 * sy;
                mom[4] += x1 * y;
                mom[3] += x2;
                mom[2] += py;
                mom[1] += x1;
                mom[0] += x0;
            }
            double xm = tx * mom[0], ym = ty * mom[0];
            m00 += mom[0];
            m10 += mom[1] + xm;
            m01 += mom[2] + ym;
            m20 += mom[3] + tx * (mom[1] * 2 + xm);
            m11 += mom[4] + tx * (mom[2] + ym) + ty * mom[1];
            m02 += mom[5] + ty * (mom[2] * 2 + ym);
        }
    scratch_put(mem);
    if (m00 <= 0)
        return 0;
    const double inv = fabs(m00) > DBL_EPSILON ? 1.0 / m00 : 0.0;    /* completeMomentState */
    const double cx = m10 * inv, cy = m01 * inv;
    const double mu20 = m20 - m10 * cx, mu11 = m11 - m10 * cy, mu02 = m02 - m01 * cy;
    win->found = 1;
    win->x = m10 / m00 + (double)win->x0;
    win->y = m01 / m00 + (double)win->y0;
    win->diameter = diameter;
    win->aspect = aspect;
    win->contrast = contrast;
    win->area = m00 / contrast;
    win->cov[0] = mu20 / m00 - 1.0 / 12;
    win->cov[1] = mu11 / m00;
    win->cov[2] = mu02 / m00 - 1.0 / 12;
    win->n_hl = n_hl;
    return 0;
none:
    scratch_put(mem);
    return 0;
}

/* ---- Python --------------------------------------------------------------------------------------------- */
/* numpy's slice of [start, stop) on an axis of n (PySlice_AdjustIndices with step 1) */
static void slice_axis(Py_ssize_t start, Py_ssize_t stop, Py_ssize_t n, Py_ssize_t *first, Py_ssize_t *len) {
    if (start < 0) { start += n; if (start < 0) start = 0; }
    else if (start > n) start = n;
    if (stop < 0) { stop += n; if (stop < 0) stop = 0; }
    else if (stop > n) stop = n;
    *first = start;
    *len = stop > start ? stop - start : 0;
}

static int parse_request(PyObject *req, Py_ssize_t width, Py_ssize_t height, window *win) {
    PyObject *pair = PySequence_Fast(req, "a request is ((x0, y0, x1, y1), near)");
    if (!pair) return -1;
    if (PySequence_Fast_GET_SIZE(pair) != 2) {
        Py_DECREF(pair);
        PyErr_SetString(PyExc_ValueError, "a request is ((x0, y0, x1, y1), near)");
        return -1;
    }
    PyObject *box = PySequence_Fast(PySequence_Fast_GET_ITEM(pair, 0), "a window is (x0, y0, x1, y1)");
    PyObject *near = PySequence_Fast_GET_ITEM(pair, 1);
    Py_ssize_t v[4];
    if (!box) { Py_DECREF(pair); return -1; }
    if (PySequence_Fast_GET_SIZE(box) != 4) {
        PyErr_SetString(PyExc_ValueError, "a window is (x0, y0, x1, y1)");
        goto fail;
    }
    for (int i = 0; i < 4; i++) {      /* integers, as slicing takes them (clipped when huge) */
        v[i] = PyNumber_AsSsize_t(PySequence_Fast_GET_ITEM(box, i), NULL);
        if (v[i] == -1 && PyErr_Occurred()) goto fail;
    }
    win->x0 = v[0];
    win->y0 = v[1];
    slice_axis(v[0], v[2], width, &win->xs, &win->w);
    slice_axis(v[1], v[3], height, &win->ys, &win->h);
    win->has_near = near != Py_None;
    if (win->has_near) {
        for (int i = 0; i < 2; i++) {
            PyObject *item = PySequence_GetItem(near, i);
            double d = item ? PyFloat_AsDouble(item) : -1.0;
            Py_XDECREF(item);
            if (d == -1.0 && PyErr_Occurred()) goto fail;
            if (i) win->ny = d; else win->nx = d;
        }
    }
    Py_DECREF(box);
    Py_DECREF(pair);
    return 0;
fail:
    Py_DECREF(box);
    Py_DECREF(pair);
    return -1;
}

/* Blob(x, y, diameter_px, ...) as the dataclass's __init__ makes it (its fields in its __dict__, in order),
 * without running Python code: cold, four Blob() calls cost more than the four windows. */
static const char *const blob_fields[8] = {"x", "y", "diameter_px", "aspect", "contrast", "area_px", "cov_px2",
                                           "highlight_px"};
static PyObject *blob_names[8], *empty_tuple;

static PyObject *make_blob(PyTypeObject *type, const window *w) {
    PyObject *blob = PyBaseObject_Type.tp_new(type, empty_tuple, NULL);
    if (!blob) return NULL;
    PyObject *v[8] = {PyFloat_FromDouble(w->x), PyFloat_FromDouble(w->y), PyFloat_FromDouble(w->diameter),
                      PyFloat_FromDouble(w->aspect), PyFloat_FromDouble(w->contrast), PyFloat_FromDouble(w->area),
                      Py_BuildValue("(ddd)", w->cov[0], w->cov[1], w->cov[2]), PyLong_FromSsize_t(w->n_hl)};
    PyObject *dict = PyDict_New();
    int bad = !dict;
    for (int i = 0; i < 8; i++) {
        bad = bad || !v[i] || PyDict_SetItem(dict, blob_names[i], v[i]) < 0;
        Py_XDECREF(v[i]);
    }
    if (bad || PyObject_GenericSetDict(blob, dict, NULL) < 0) Py_CLEAR(blob);
    Py_XDECREF(dict);
    return blob;
}

/* the marker config's fields, as the Python path reads them */
static int read_params(PyObject *cfg, params *p) {
    static const char *const ints[4] = {"hue_lo", "hue_hi", "sat_min", "val_min"};
    static const char *const floats[4] = {"min_diameter_px", "max_diameter_px", "max_aspect", "min_fill"};
    int *iv[4] = {&p->hsv.lo[0], &p->hsv.hi[0], &p->hsv.lo[1], &p->hsv.lo[2]};
    double *fv[4] = {&p->min_d, &p->max_d, &p->max_aspect, &p->min_fill};
    for (int i = 0; i < 8; i++) {
        PyObject *o = PyObject_GetAttrString(cfg, i < 4 ? ints[i] : floats[i - 4]);
        if (!o) return -1;
        if (i < 4) {
            long v = PyLong_AsLong(o);
            *iv[i] = (int)(v < -1 ? -1 : v > 256 ? 256 : v);    /* (validated: 0..255) */
        } else
            *fv[i - 4] = PyFloat_AsDouble(o);
        Py_DECREF(o);
        if (PyErr_Occurred()) return -1;
    }
    p->hsv.hi[1] = p->hsv.hi[2] = 255;
    return 0;
}

/* The last config's fields: a MarkerConfig is frozen, and the reference held keeps its address from being
 * reused by another. (Cold, reading eight attributes costs ~20 us.) */
static PyObject *last_cfg;
static params last_params;

static int get_params(PyObject *cfg, params *p) {
    if (cfg != last_cfg) {
        if (read_params(cfg, &last_params) < 0) {
            Py_CLEAR(last_cfg);
            return -1;
        }
        Py_XSETREF(last_cfg, Py_NewRef(cfg));
    }
    p->hsv = last_params.hsv;
    p->min_d = last_params.min_d, p->max_d = last_params.max_d;
    p->max_aspect = last_params.max_aspect, p->min_fill = last_params.min_fill;
    return 0;
}

/* The chroma axis as cv2.transform takes it: 3 float32 (float64 ones rounded to float32); 1 if it is no such
 * array. The last axis's buffer stays exported while the same array comes back (cold, exporting it costs ~5 us):
 * its values are read each call, so an axis changed in place is seen. */
static PyObject *last_axis;
static Py_buffer last_axis_view;

static int get_axis(PyObject *axis, axis3 *a) {
    if (axis != last_axis) {
        if (last_axis) {
            PyBuffer_Release(&last_axis_view);
            Py_CLEAR(last_axis);
        }
        Py_buffer v;
        if (PyObject_GetBuffer(axis, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            return 1;
        }
        if (!v.format || v.len != 3 * v.itemsize || (strcmp(v.format, "f") != 0 && strcmp(v.format, "d") != 0)) {
            PyBuffer_Release(&v);
            return 1;
        }
        last_axis_view = v;
        last_axis = Py_NewRef(axis);
    }
    if (last_axis_view.itemsize == 4) {
        const float *f = last_axis_view.buf;
        a->m0 = f[0], a->m1 = f[1], a->m2 = f[2];
    } else {
        const double *d = last_axis_view.buf;
        a->m0 = (float)d[0], a->m1 = (float)d[1], a->m2 = (float)d[2];
    }
    return 0;
}

/* Load a window's rows towards the cache: a row is in another page, where the hardware prefetcher stops, and
 * cold (the loop sleeps between frames) these loads are the largest cost; issued together they overlap.
 * (Software prefetches do not help here: they are dropped on a TLB miss.) */
static volatile unsigned char prefetch_sink;

static void prefetch_window(const Py_buffer *view, const window *w) {
    if (w->w < 4 || w->h < 4) return;
    const unsigned char *row = (const unsigned char *)view->buf + w->ys * view->strides[0] + w->xs * 3;
    unsigned char sum = 0;
    for (Py_ssize_t y = 0; y < w->h; y++, row += view->strides[0])
        for (Py_ssize_t off = 0; off < 3 * w->w; off += 64)
            sum += row[off];
    prefetch_sink = sum;
}

static PyObject *py_refine(PyObject *self, PyObject *args) {
    PyObject *image, *requests, *cfg, *axis, *blob_type;
    if (!PyArg_ParseTuple(args, "OOOOO!:refine", &image, &requests, &cfg, &axis, &PyType_Type, &blob_type))
        return NULL;
    if (((PyTypeObject *)blob_type)->tp_dictoffset == 0)
        return PyErr_Format(PyExc_TypeError, "Blob must be a class with a __dict__");
    params p;
    Py_buffer view;
    if (get_axis(axis, &p.axis))
        Py_RETURN_NOTIMPLEMENTED;
    if (PyObject_GetBuffer(image, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        Py_RETURN_NOTIMPLEMENTED;
    }
    if (view.ndim != 3 || view.shape[2] != 3 || view.itemsize != 1 || !view.format
            || strcmp(view.format, "B") != 0) {
        PyBuffer_Release(&view);
        Py_RETURN_NOTIMPLEMENTED;
    }
    PyObject *seq = NULL, *out = NULL;
    window *wins = NULL;
    seq = PySequence_Fast(requests, "requests must be a sequence");
    if (!seq) goto done;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    wins = PyMem_Calloc(n ? n : 1, sizeof(window));
    if (!wins) { PyErr_NoMemory(); goto done; }
    for (Py_ssize_t i = 0; i < n; i++)
        if (parse_request(PySequence_Fast_GET_ITEM(seq, i), view.shape[1], view.shape[0], wins + i) < 0)
            goto done;
    for (Py_ssize_t i = 0; i < n; i++)       /* under way while the config is read */
        prefetch_window(&view, wins + i);
    if (get_params(cfg, &p) < 0) goto done;
    int nomem = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n && !nomem; i++) {
        if (wins[i].w >= 4 && wins[i].h >= 4)      /* smaller windows give None */
            nomem = refine_window(view.buf, view.strides[0], &p, wins + i) < 0;
    }
    Py_END_ALLOW_THREADS
    if (nomem) { PyErr_NoMemory(); goto done; }
    out = PyList_New(n);
    if (!out) goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *b = wins[i].found ? make_blob((PyTypeObject *)blob_type, wins + i) : Py_NewRef(Py_None);
        if (!b) { Py_CLEAR(out); goto done; }
        PyList_SET_ITEM(out, i, b);
    }
done:
    PyMem_Free(wins);
    Py_XDECREF(seq);
    PyBuffer_Release(&view);
    return out;
}

static PyObject *py_hsv_mask(PyObject *self, PyObject *args) {
    Py_buffer bgr, out;
    hsv_range q;
    if (!PyArg_ParseTuple(args, "y*(iii)(iii)w*:hsv_mask", &bgr, &q.lo[0], &q.lo[1], &q.lo[2], &q.hi[0],
                          &q.hi[1], &q.hi[2], &out))
        return NULL;
    Py_ssize_t n = bgr.len / 3;
    if (bgr.len % 3 || out.len != n) {
        PyBuffer_Release(&bgr);
        PyBuffer_Release(&out);
        return PyErr_Format(PyExc_ValueError, "bgr holds 3 bytes a pixel and out 1 (%zd, %zd)", bgr.len, out.len);
    }
    const unsigned char *s = bgr.buf;
    unsigned char *d = out.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++, s += 3)
        d[i] = hsv_in_range(s[0], s[1], s[2], &q) ? 255 : 0;
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&bgr);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
}

static PyObject *py_hsv(PyObject *self, PyObject *args) {
    Py_buffer bgr, out;
    if (!PyArg_ParseTuple(args, "y*w*:hsv", &bgr, &out))
        return NULL;
    if (bgr.len % 3 || out.len != bgr.len) {
        PyBuffer_Release(&bgr);
        PyBuffer_Release(&out);
        return PyErr_Format(PyExc_ValueError, "bgr and out hold 3 bytes a pixel (%zd, %zd)", bgr.len, out.len);
    }
    const unsigned char *s = bgr.buf;
    unsigned char *d = out.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < bgr.len; i += 3) {
        int vmin, v = hsv_v(s[i], s[i + 1], s[i + 2], &vmin);
        d[i] = (unsigned char)hsv_h(s[i], s[i + 1], s[i + 2], v, v - vmin);
        d[i + 1] = (unsigned char)hsv_s(v, v - vmin);
        d[i + 2] = (unsigned char)v;
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&bgr);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
}

static PyObject *py_chroma(PyObject *self, PyObject *args) {
    Py_buffer bgr, out;
    axis3 a;
    if (!PyArg_ParseTuple(args, "y*fffw*:chroma", &bgr, &a.m0, &a.m1, &a.m2, &out))
        return NULL;
    Py_ssize_t n = bgr.len / 3;
    if (bgr.len % 3 || out.len != n * (Py_ssize_t)sizeof(float) || n > INT32_MAX) {
        PyBuffer_Release(&bgr);
        PyBuffer_Release(&out);
        return PyErr_Format(PyExc_ValueError, "bgr holds 3 bytes a pixel and out a float32 (%zd, %zd)", bgr.len,
                            out.len);
    }
    Py_BEGIN_ALLOW_THREADS
    chroma_rows(bgr.buf, 3 * n, (int)n, 1, a, out.buf, n);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&bgr);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"refine", py_refine, METH_VARARGS,
     "refine(image, requests, cfg, axis, Blob) -> [Blob | None]: rig.vision._blobs.refine_blobs, reading only the "
     "windows; NotImplemented unless image is a C-contiguous uint8 H x W x 3 array and axis 3 float32/64."},
    {"hsv_mask", py_hsv_mask, METH_VARARGS,
     "hsv_mask(bgr, (h, s, v) lo, (h, s, v) hi, out): cv2.inRange(cv2.cvtColor(bgr, BGR2HSV), lo, hi) of n pixels "
     "(3n bytes) into out (n bytes)."},
    {"hsv", py_hsv, METH_VARARGS,
     "hsv(bgr, out): cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV) of n pixels (3n bytes) into out (3n bytes)."},
    {"chroma", py_chroma, METH_VARARGS,
     "chroma(bgr, a0, a1, a2, out): cv2.transform(bgr as float32, [[a0, a1, a2]]) of n pixels into out "
     "(n float32)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "rig.vision._refine",
    "The marker refinement of rig.vision._blobs.refine_blobs in C (see the header of rig/vision/_refine.c).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__refine(void) {
    init_tables();
#ifdef HAVE_FMA_PATH
    __builtin_cpu_init();
    use_fma = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#endif
    empty_tuple = PyTuple_New(0);
    for (int i = 0; i < 8; i++)
        if (!empty_tuple || !(blob_names[i] = PyUnicode_InternFromString(blob_fields[i])))
            return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "fused_chroma", use_fma) < 0)
        Py_CLEAR(m);
    return m;
}
