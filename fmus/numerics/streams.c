/* SeedSequence, PCG64 and NumPy's ziggurat in portable C99 (64-bit words only, no 128-bit type). */
#include "streams.h"

#include <math.h>

#include "ziggurat.h" /* generated from NumPy's tables: ZIGGURAT_WI, ZIGGURAT_KI, ZIGGURAT_FI, R, INV_R */

#define MASK32 0xFFFFFFFFu

/* SeedSequence works on 32-bit words; here they live in 64-bit words and every product is masked. */
static uint64_t hashmix(uint64_t value, uint64_t *hash_const) {
    value ^= *hash_const;
    *hash_const = (*hash_const * 0x931E8875u) & MASK32;
    value = (value * *hash_const) & MASK32;
    return value ^ (value >> 16);
}

static uint64_t mix(uint64_t x, uint64_t y) {
    uint64_t result = (0xCA01F9DDu * x - 0x4973F715u * y) & MASK32;
    return result ^ (result >> 16);
}

/* NumPy's _int_to_uint32_array: little-endian 32-bit words, at least one. */
static int words(uint64_t value, uint64_t *out) {
    int count = 0;
    do {
        out[count++] = value & MASK32;
        value >>= 32;
    } while (value);
    return count;
}

/* The pool of SeedSequence (size 4) and generate_state(4, uint64). */
static void seed_state(const uint64_t *entropy, int count, uint64_t state[4]) {
    uint64_t hash_const = 0x43B0D7E5u, pool[4], hash_b = 0x8B51F9DDu;
    int i, j;
    for (i = 0; i < 4; i++) pool[i] = hashmix(i < count ? entropy[i] : 0u, &hash_const);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++)
            if (i != j) pool[j] = mix(pool[j], hashmix(pool[i], &hash_const));
    for (i = 4; i < count; i++)
        for (j = 0; j < 4; j++) pool[j] = mix(pool[j], hashmix(entropy[i], &hash_const));
    for (i = 0; i < 4; i++) state[i] = 0;
    for (i = 0; i < 8; i++) {
        uint64_t value = pool[i % 4] ^ hash_b;
        hash_b = (hash_b * 0x58F38DEDu) & MASK32;
        value = (value * hash_b) & MASK32;
        value ^= value >> 16;
        state[i / 2] |= value << (32 * (i % 2));
    }
}

/* high 64 bits of the 128-bit product a b */
static uint64_t multiply_high(uint64_t a, uint64_t b) {
    uint64_t a_lo = a & MASK32, a_hi = a >> 32, b_lo = b & MASK32, b_hi = b >> 32;
    uint64_t lo_lo = a_lo * b_lo, hi_lo = a_hi * b_lo, lo_hi = a_lo * b_hi;
    uint64_t cross = (lo_lo >> 32) + (hi_lo & MASK32) + lo_hi;
    return a_hi * b_hi + (hi_lo >> 32) + (cross >> 32);
}

/* state = state MULT + inc (mod 2^128), MULT = 0x2360ED051FC65DA44385DF649FCCF645 */
static void step(Stream *s) {
    const uint64_t mult_hi = 0x2360ED051FC65DA4u, mult_lo = 0x4385DF649FCCF645u;
    uint64_t product_lo = s->lo * mult_lo;
    uint64_t product_hi = multiply_high(s->lo, mult_lo) + s->hi * mult_lo + s->lo * mult_hi;
    uint64_t new_lo = product_lo + s->inc_lo;
    s->hi = product_hi + s->inc_hi + (new_lo < product_lo ? 1u : 0u);
    s->lo = new_lo;
}

/* PCG's XSL-RR output of the state after one step */
static uint64_t next64(Stream *s) {
    uint64_t value, rotation;
    step(s);
    value = s->hi ^ s->lo;
    rotation = s->hi >> 58;
    return (value >> rotation) | (value << ((64 - rotation) & 63));
}

static double next_double(Stream *s) { return (double)(next64(s) >> 11) * (1.0 / 9007199254740992.0); }

/* PCG64 seeded by the SeedSequence of this entropy */
static void seed_entropy(Stream *stream, const uint64_t *entropy, int count) {
    uint64_t state[4], lo;
    seed_state(entropy, count, state);
    /* NumPy seeds PCG64 with state = generate_state[0:2], increment = generate_state[2:4] */
    stream->inc_hi = (state[2] << 1) | (state[3] >> 63);
    stream->inc_lo = (state[3] << 1) | 1u;
    stream->hi = stream->lo = 0;
    step(stream);
    lo = stream->lo + state[1];
    stream->hi += state[0] + (lo < stream->lo ? 1u : 0u);
    stream->lo = lo;
    step(stream);
}

void stream_seed(Stream *stream, uint64_t seed, uint64_t purpose, uint64_t path) {
    uint64_t entropy[12] = {0};
    int seed_words = words(seed, entropy), count = seed_words > 4 ? seed_words : 4;
    /* the spawn key pads the run entropy to the pool size */
    count += words(purpose, entropy + count);
    count += words(path, entropy + count);
    seed_entropy(stream, entropy, count);
}

void stream_seed_plain(Stream *stream, uint64_t seed) {
    uint64_t entropy[2];
    seed_entropy(stream, entropy, words(seed, entropy)); /* no spawn key: no padding */
}

double stream_normal(Stream *s) {
    for (;;) {
        uint64_t bits = next64(s), magnitude;
        int index = (int)(bits & 0xFF);
        double x;
        bits >>= 8;
        magnitude = (bits >> 1) & 0x000FFFFFFFFFFFFFu;
        x = (double)magnitude * ZIGGURAT_WI[index];
        if (bits & 1u) x = -x;
        if (magnitude < ZIGGURAT_KI[index]) return x;
        if (index == 0) { /* the tail */
            for (;;) {
                double xx = -ZIGGURAT_INV_R * log1p(-next_double(s));
                double yy = -log1p(-next_double(s));
                if (yy + yy > xx * xx) return ((magnitude >> 8) & 1u) ? -(ZIGGURAT_R + xx) : ZIGGURAT_R + xx;
            }
        }
        if ((ZIGGURAT_FI[index - 1] - ZIGGURAT_FI[index]) * next_double(s) + ZIGGURAT_FI[index] < exp(-0.5 * x * x))
            return x;
    }
}
