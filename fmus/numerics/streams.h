/* The random streams of fmu-hinf in C: SeedSequence(seed, spawn_key=(purpose, path)), PCG64 and the
 * ziggurat of NumPy's Generator.standard_normal, bit for bit (fmu_hinf.core.streams). */
#ifndef FMU_HINF_STREAMS_H
#define FMU_HINF_STREAMS_H

#include <stdint.h>

#define PURPOSE_BROWNIAN 0 /* the purposes of fmu_hinf.core.streams: dW, then v1, v2, v3 */

typedef struct {
    uint64_t hi, lo, inc_hi, inc_lo; /* 128-bit state and increment as two words each */
} Stream;

/* The stream NumPy makes with Generator(PCG64(SeedSequence(seed, spawn_key=(purpose, path)))). */
void stream_seed(Stream *stream, uint64_t seed, uint64_t purpose, uint64_t path);
/* The stream NumPy makes with Generator(PCG64(seed)): SeedSequence(seed), no spawn key
   (fmu_hinf.core.streams.plain_generator). */
void stream_seed_plain(Stream *stream, uint64_t seed);
/* The next draw of standard_normal(). */
double stream_normal(Stream *stream);

#endif
