/* The XAE face model (M1, a timm ViT) on one 50x50 crop, in one call: what online inference runs per frame.
 *
 * Why C: at 145 tokens x 42 dimensions a frame is ~26 M multiply-adds and 630 k exponentials, split into ~90
 * operations too small for a BLAS or torch to run near the core's speed; here every loop has its sizes fixed at
 * compile time (VIT_* below, passed by vit_native.py, which compiles this file once per machine and model shape)
 * and runs on AVX2 + FMA registers. The arithmetic is FaceViT's (the tests compare them frame by frame):
 *
 *  - activations are kept transposed, features x tokens (tokens padded from 145 to NP = 152, whole 8-float
 *    vectors), so every linear layer is W (M x K) times an (K x NP) matrix and every LayerNorm runs down columns;
 *    the pad columns carry finite junk that never reaches a real token (every loop over keys stops at NT);
 *  - the weights come folded by FrameViT (models.py): LayerNorm affines inside the next linear layer, the
 *    input normalisation and positional embedding inside the patch embedding, the attention scale times log2(e)
 *    inside W_q, so the softmax is exp2 of the scores (with the max shift: a true softmax, no overflow);
 *  - the last block computes the CLS query only (only the CLS token's output is used) and returns its softmax
 *    row: the real attention the block applies.
 *
 * Parameter layout (floats, in this order; FrameViT._fold writes it):
 *   patch_w (D x 48)  x_init (D x NP: CLS + positional and patch biases, pad columns 0)
 *   per block: w_qkv (3D x D), b_qkv (3D), w_proj (D x D), b_proj (D), w_fc1 (F x D), b_fc1 (F),
 *              w_fc2 (D x F), b_fc2 (D), eps1, eps2
 *   head_w (OUT x D), head_b (OUT), head_eps
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#if !defined(VIT_D) || !defined(VIT_H) || !defined(VIT_F) || !defined(VIT_OUT) || !defined(VIT_DEPTH)
#error "compile with -DVIT_D=... -DVIT_H=... -DVIT_F=... -DVIT_OUT=... -DVIT_DEPTH=..."
#endif
#if VIT_D % 6 || VIT_F % 6 || VIT_D % VIT_H
#error "the embedding and the MLP width must be multiples of 6, the embedding of the head count"
#endif

#define D VIT_D
#define H VIT_H
#define HD (VIT_D / VIT_H)
#define F VIT_F
#define OUT VIT_OUT
#define DEPTH VIT_DEPTH
#define CROP 50
#define PATCH 4
#define GRID 12
#define PIX (PATCH * PATCH * 3) /* 48 values per patch */
#define NT (1 + GRID * GRID)    /* 145 tokens */
#define NP 152                  /* tokens padded to 19 vectors */
#define NV (NP / 8)

#define BLOCK_FLOATS (3 * D * D + 3 * D + D * D + D + F * D + F + D * F + D + 2)

long vit_param_floats(void) { return (long)D * PIX + (long)D * NP + (long)DEPTH * BLOCK_FLOATS + OUT * D + OUT + 1; }

/* scratch: x, h, qkv (3D), o, fc1 (F), pixels (48) as feature x NP matrices; the attention's keys x 8 queries
 * block; the CLS token's vectors in the last block (query, c, its norm, the output, the MLP's hidden layer) */
#define SCRATCH_FLOATS ((long)(D + D + 3 * D + D + F + PIX) * NP + 8 * NT + 4 * D + F)
long vit_scratch_floats(void) { return SCRATCH_FLOATS; }

/* The kernel uses AVX2 and FMA: the caller asks first (this function itself is plain x86-64). */
int vit_cpu_ok(void)
{
#if defined(__x86_64__) && defined(__GNUC__)
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    return 0;
#endif
}

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define KERNEL __attribute__((target("avx2,fma")))
#define INLINE static inline __attribute__((always_inline, target("avx2,fma")))

/* 2^x for x <= 0 (x >= -126 after the clamp): 2^n times a degree-5 polynomial of the fraction f in [-0.5, 0.5]
 * (fitted to 2^f for least relative error: 2.4e-7 in float32, float32's own rounding is 6e-8). n is rounded by
 * the 1.5 * 2^23 trick: adding it leaves round(x) in the low mantissa bits. */
INLINE __m256 exp2_ps(__m256 x)
{
    const __m256 magic = _mm256_set1_ps(12582912.0f);
    x = _mm256_max_ps(x, _mm256_set1_ps(-126.0f));
    __m256 t = _mm256_add_ps(x, magic);
    __m256 f = _mm256_sub_ps(x, _mm256_sub_ps(t, magic));
    /* Estrin's scheme: three independent pairs, then f^2 and f^4 (a shorter dependency chain than Horner) */
    __m256 f2 = _mm256_mul_ps(f, f);
    __m256 p01 = _mm256_fmadd_ps(_mm256_set1_ps(6.931469440460205e-1f), f, _mm256_set1_ps(1.0000001192092896f));
    __m256 p23 = _mm256_fmadd_ps(_mm256_set1_ps(5.550713464617729e-2f), f, _mm256_set1_ps(2.4022120237350464e-1f));
    __m256 p45 = _mm256_fmadd_ps(_mm256_set1_ps(1.3276422396302223e-3f), f, _mm256_set1_ps(9.675540961325169e-3f));
    __m256 p = _mm256_fmadd_ps(_mm256_fmadd_ps(p45, f2, p23), f2, p01);
    __m256i n = _mm256_sub_epi32(_mm256_castps_si256(t), _mm256_castps_si256(magic));
    return _mm256_mul_ps(p, _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_add_epi32(n, _mm256_set1_epi32(127)), 23)));
}

/* Exact GELU, x/2 (1 + erf(x / sqrt 2)), with erf from Abramowitz & Stegun 7.1.26 (absolute error < 1.5e-7). */
INLINE __m256 gelu_ps(__m256 x)
{
    const __m256 one = _mm256_set1_ps(1.0f);
    __m256 z = _mm256_mul_ps(x, _mm256_set1_ps(0.70710678118654752f));
    __m256 sign = _mm256_and_ps(z, _mm256_set1_ps(-0.0f));
    __m256 a = _mm256_andnot_ps(_mm256_set1_ps(-0.0f), z);
    __m256 den = _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), a, one), t = _mm256_rcp_ps(den);
    t = _mm256_mul_ps(t, _mm256_fnmadd_ps(den, t, _mm256_set1_ps(2.0f))); /* 1 / den: one Newton step, 2e-7 */
    __m256 p = _mm256_set1_ps(1.061405429f);
    p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-1.453152027f));
    p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(1.421413741f));
    p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-0.284496736f));
    p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(0.254829592f));
    p = _mm256_mul_ps(p, t);
    __m256 e = exp2_ps(_mm256_mul_ps(_mm256_mul_ps(a, a), _mm256_set1_ps(-1.4426950408889634f)));
    __m256 erf = _mm256_or_ps(_mm256_fnmadd_ps(p, e, one), sign);
    return _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5f), x), _mm256_add_ps(one, erf));
}

/* 6 rows of C (6 x NP) = [C +] bias + W (6 x K) . B (K x NP), two vectors of tokens at a time: 12 accumulators,
 * two loads and one broadcast fill the 16 registers */
INLINE void gemm_rows(const float *W, int K, const float *bias, const float *B, float *C, int acc)
{
    enum { R = 6 };
    int v = 0;
    for (; v + 2 <= NV; v += 2) {
        __m256 c0[6], c1[6];
        for (int r = 0; r < R; r++) {
            __m256 b = bias ? _mm256_set1_ps(bias[r]) : _mm256_setzero_ps();
            c0[r] = acc ? _mm256_add_ps(b, _mm256_loadu_ps(C + r * NP + 8 * v)) : b;
            c1[r] = acc ? _mm256_add_ps(b, _mm256_loadu_ps(C + r * NP + 8 * v + 8)) : b;
        }
        for (int k = 0; k < K; k++) {
            __m256 b0 = _mm256_loadu_ps(B + k * NP + 8 * v), b1 = _mm256_loadu_ps(B + k * NP + 8 * v + 8);
            for (int r = 0; r < R; r++) {
                __m256 w = _mm256_broadcast_ss(W + r * K + k);
                c0[r] = _mm256_fmadd_ps(w, b0, c0[r]);
                c1[r] = _mm256_fmadd_ps(w, b1, c1[r]);
            }
        }
        for (int r = 0; r < R; r++) {
            _mm256_storeu_ps(C + r * NP + 8 * v, c0[r]);
            _mm256_storeu_ps(C + r * NP + 8 * v + 8, c1[r]);
        }
    }
    for (; v < NV; v++) { /* NV is odd: the last vector alone */
        __m256 c0[6];
        for (int r = 0; r < R; r++) {
            __m256 b = bias ? _mm256_set1_ps(bias[r]) : _mm256_setzero_ps();
            c0[r] = acc ? _mm256_add_ps(b, _mm256_loadu_ps(C + r * NP + 8 * v)) : b;
        }
        for (int k = 0; k < K; k++) {
            __m256 b0 = _mm256_loadu_ps(B + k * NP + 8 * v);
            for (int r = 0; r < R; r++)
                c0[r] = _mm256_fmadd_ps(_mm256_broadcast_ss(W + r * K + k), b0, c0[r]);
        }
        for (int r = 0; r < R; r++)
            _mm256_storeu_ps(C + r * NP + 8 * v, c0[r]);
    }
}

/* C (M x NP) = [C +] bias + W (M x K, row-major) . B (K x NP), six rows at a time (M is: D and F are multiples
 * of 6, checked by vit_native.py) */
KERNEL static void gemm(int M, int K, const float *W, const float *bias, const float *B, float *C, int acc)
{
    for (int m = 0; m < M; m += 6)
        gemm_rows(W + m * K, K, bias ? bias + m : NULL, B, C + m * NP, acc);
}

/* Softmax attention of every token over all NT, per head, vectorised over the queries, 8 at a time: a pass over
 * the keys computes their scores (q^T held in registers) into an NT x 8 block that stays in L1, with its maximum
 * per query; a second pass exponentiates (exp2 of the shifted scores), sums, and accumulates the values, divided
 * by the sums at the end. qkv holds q^T, k^T, v^T (3D x NP), the scores already scaled to log2 units; writes o^T
 * (D x NP); s is NT x 8 scratch. */
KERNEL static void attention_all(const float *qkv, float *o, float *s)
{
    const float *qT = qkv, *kT = qkv + D * NP, *vT = qkv + 2 * D * NP;
    for (int h = 0; h < H; h++) {
        const float *q = qT + h * HD * NP, *k = kT + h * HD * NP, *v = vT + h * HD * NP;
        float *out = o + h * HD * NP;
        for (int c = 0; c < NV; c++) {
            __m256 qc[HD], mx = _mm256_set1_ps(-INFINITY);
            for (int d = 0; d < HD; d++)
                qc[d] = _mm256_loadu_ps(q + d * NP + 8 * c);
            for (int j = 0; j < NT; j++) {
                __m256 sc = _mm256_mul_ps(_mm256_broadcast_ss(k + j), qc[0]);
                for (int d = 1; d < HD; d++)
                    sc = _mm256_fmadd_ps(_mm256_broadcast_ss(k + d * NP + j), qc[d], sc);
                _mm256_storeu_ps(s + 8 * j, sc);
                mx = _mm256_max_ps(mx, sc);
            }
            __m256 sum = _mm256_setzero_ps(), acc[HD];
            for (int d = 0; d < HD; d++)
                acc[d] = _mm256_setzero_ps();
            for (int j = 0; j < NT; j++) {
                __m256 e = exp2_ps(_mm256_sub_ps(_mm256_loadu_ps(s + 8 * j), mx));
                sum = _mm256_add_ps(sum, e);
                for (int d = 0; d < HD; d++)
                    acc[d] = _mm256_fmadd_ps(_mm256_broadcast_ss(v + d * NP + j), e, acc[d]);
            }
            __m256 inv = _mm256_div_ps(_mm256_set1_ps(1.0f), sum);
            for (int d = 0; d < HD; d++)
                _mm256_storeu_ps(out + d * NP + 8 * c, _mm256_mul_ps(acc[d], inv));
        }
    }
}

/* LayerNorm without affine of every token (column) of x (D x NP) into h: two passes, as torch. */
KERNEL static void layer_norm_columns(const float *x, float *h, float eps)
{
    const __m256 inv_d = _mm256_set1_ps(1.0f / D), one = _mm256_set1_ps(1.0f);
    for (int v = 0; v < NV; v++) {
        __m256 s = _mm256_setzero_ps();
        for (int d = 0; d < D; d++)
            s = _mm256_add_ps(s, _mm256_loadu_ps(x + d * NP + 8 * v));
        __m256 mean = _mm256_mul_ps(s, inv_d), q = _mm256_setzero_ps();
        for (int d = 0; d < D; d++) {
            __m256 c = _mm256_sub_ps(_mm256_loadu_ps(x + d * NP + 8 * v), mean);
            q = _mm256_fmadd_ps(c, c, q);
        }
        __m256 var = _mm256_mul_ps(q, inv_d);
        __m256 r = _mm256_div_ps(one, _mm256_sqrt_ps(_mm256_add_ps(var, _mm256_set1_ps(eps))));
        for (int d = 0; d < D; d++)
            _mm256_storeu_ps(h + d * NP + 8 * v, _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + d * NP + 8 * v), mean), r));
    }
}

KERNEL static void gelu_all(float *x, long n)
{
    for (long i = 0; i + 8 <= n; i += 8)
        _mm256_storeu_ps(x + i, gelu_ps(_mm256_loadu_ps(x + i)));
}
#endif /* x86-64 */

/* -- the CLS token's path through the last block: a few thousand operations, plain C ------------------------------ */
static void matvec(int M, int K, const float *W, const float *bias, const float *x, long stride, float *out, int acc)
{
    for (int m = 0; m < M; m++) {
        float s = bias[m];
        for (int k = 0; k < K; k++)
            s += W[m * K + k] * x[k * stride];
        out[m] = acc ? out[m] + s : s;
    }
}

/* The CLS token's attention over all NT, per head: its query q (D) and k^T, v^T in qkv (3D x NP), in log2 units;
 * writes column 0 of o^T (D x NP) and the probabilities per head into att (H x NT). */
static void cls_attention(const float *q, const float *qkv, float *o, float *att)
{
    const float *kT = qkv + D * NP, *vT = qkv + 2 * D * NP;
    for (int h = 0; h < H; h++) {
        float *p = att + h * NT, mx = -INFINITY, sum = 0.0f;
        for (int j = 0; j < NT; j++) {
            float s = 0.0f;
            for (int d = 0; d < HD; d++)
                s += q[h * HD + d] * kT[(h * HD + d) * NP + j];
            p[j] = s;
            mx = s > mx ? s : mx;
        }
        for (int j = 0; j < NT; j++)
            sum += p[j] = exp2f(p[j] - mx);
        for (int j = 0; j < NT; j++)
            p[j] /= sum;
        for (int d = 0; d < HD; d++) {
            float s = 0.0f;
            for (int j = 0; j < NT; j++)
                s += p[j] * vT[(h * HD + d) * NP + j];
            o[(h * HD + d) * NP] = s;
        }
    }
}

static void layer_norm_vector(const float *x, float *h, float eps)
{
    float s = 0.0f, q = 0.0f;
    for (int d = 0; d < D; d++)
        s += x[d];
    const float mean = s / D;
    for (int d = 0; d < D; d++)
        q += (x[d] - mean) * (x[d] - mean);
    const float r = 1.0f / sqrtf(q / D + eps);
    for (int d = 0; d < D; d++)
        h[d] = (x[d] - mean) * r;
}

/* One frame: crop (50 x 50 x 3 uint8, RGB) -> emb (OUT) and att (H x NT), the last block's CLS attention rows.
 * Returns 0, or -1 where this CPU cannot run the kernel (the caller checks vit_cpu_ok first). */
int vit_frame(const float *params, float *scratch, const uint8_t *crop, float *emb, float *att)
{
#if defined(__x86_64__) && defined(__GNUC__)
    float *x = scratch, *hn = x + D * NP, *qkv = hn + D * NP, *o = qkv + 3 * D * NP, *f1 = o + D * NP;
    float *pix = f1 + F * NP, *blk = pix + PIX * NP, *q = blk + 8 * NT, *c = q + D, *hc = c + D, *c2 = hc + D;
    float *g = c2 + D;
    const float *patch_w = params, *x_init = patch_w + D * PIX, *blocks = x_init + D * NP;

    for (int gi = 0; gi < GRID; gi++) /* patches row by row; a patch's pixels in (row, column, channel) order */
        for (int gj = 0; gj < GRID; gj++)
            for (int i = 0; i < PATCH; i++)
                for (int j = 0; j < PATCH; j++)
                    for (int ch = 0; ch < 3; ch++)
                        pix[((i * PATCH + j) * 3 + ch) * NP + 1 + gi * GRID + gj] =
                            crop[((gi * PATCH + i) * CROP + gj * PATCH + j) * 3 + ch];
    memcpy(x, x_init, sizeof(float) * D * NP);
    gemm(D, PIX, patch_w, NULL, pix, x, 1);

    for (int b = 0; b < DEPTH; b++) {
        const float *w = blocks + (long)b * BLOCK_FLOATS;
        const float *w_qkv = w, *b_qkv = w_qkv + 3 * D * D, *w_proj = b_qkv + 3 * D, *b_proj = w_proj + D * D;
        const float *w_fc1 = b_proj + D, *b_fc1 = w_fc1 + F * D, *w_fc2 = b_fc1 + F, *b_fc2 = w_fc2 + D * F;
        const float eps1 = b_fc2[D], eps2 = b_fc2[D + 1];
        layer_norm_columns(x, hn, eps1);
        if (b < DEPTH - 1) {
            gemm(3 * D, D, w_qkv, b_qkv, hn, qkv, 0);
            attention_all(qkv, o, blk);
            gemm(D, D, w_proj, b_proj, o, x, 1);
            layer_norm_columns(x, hn, eps2);
            gemm(F, D, w_fc1, b_fc1, hn, f1, 0);
            gelu_all(f1, (long)F * NP);
            gemm(D, F, w_fc2, b_fc2, f1, x, 1);
        } else { /* the CLS token only: keys and values of all tokens, one query */
            gemm(2 * D, D, w_qkv + D * D, b_qkv + D, hn, qkv + D * NP, 0);
            matvec(D, D, w_qkv, b_qkv, hn, NP, q, 0);
            cls_attention(q, qkv, o, att);
            for (int d = 0; d < D; d++)
                c[d] = x[d * NP];
            matvec(D, D, w_proj, b_proj, o, NP, c, 1);
            layer_norm_vector(c, hc, eps2);
            matvec(F, D, w_fc1, b_fc1, hc, 1, g, 0);
            for (int j = 0; j < F; j++)
                g[j] = 0.5f * g[j] * (1.0f + erff(g[j] * 0.70710678118654752f));
            memcpy(c2, c, sizeof(float) * D);
            matvec(D, F, w_fc2, b_fc2, g, 1, c2, 1);
        }
    }
    const float *head_w = blocks + (long)DEPTH * BLOCK_FLOATS, *head_b = head_w + OUT * D;
    layer_norm_vector(c2, hc, head_b[OUT]);
    matvec(OUT, D, head_w, head_b, hc, 1, emb, 0);
    return 0;
#else
    (void)params; (void)scratch; (void)crop; (void)emb; (void)att;
    return -1;
#endif
}
