/* Test-only entry points into the native FMUs' numerics: loops that would cost a ctypes call per element. */
#include <stddef.h>
#include <stdint.h>

#include "streams.h"
#include "timegrid.h"

/* count draws of the stream NumPy's Generator(PCG64(SeedSequence(seed, spawn_key=(purpose, path)))) gives */
void harness_normals(uint64_t seed, uint64_t purpose, uint64_t path, double *out, size_t count) {
    Stream stream;
    size_t i;
    stream_seed(&stream, seed, purpose, path);
    for (i = 0; i < count; i++) out[i] = stream_normal(&stream);
}

/* count draws of the stream NumPy's Generator(PCG64(seed)) gives */
void harness_plain_normals(uint64_t seed, double *out, size_t count) {
    Stream stream;
    size_t i;
    stream_seed_plain(&stream, seed);
    for (i = 0; i < count; i++) out[i] = stream_normal(&stream);
}

/* the communication grid from its events, one grid_locate per point; returns the number of points */
int harness_grid(const double *events, int count, double h, double *points, int capacity) {
    double t = events[0], point, step;
    int k = 0;
    while (k < capacity) {
        grid_locate(events, count, h, t, &point, &step);
        points[k++] = point;
        if (same_time(point, events[count - 1])) break;
        t = point + step;
    }
    return k;
}
