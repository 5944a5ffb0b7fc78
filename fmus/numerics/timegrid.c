/* The communication grid and the time tolerance (see timegrid.h). */
#include "timegrid.h"

#include <math.h>
#include <stddef.h>

int same_time(double a, double b) { return fabs(a - b) <= TIME_TOLERANCE * fmax(1.0, fmax(fabs(a), fabs(b))); }

double time_tolerance(double t) { return TIME_TOLERANCE * fmax(1.0, fabs(t)); }

int stage_at(double t, double tN, double T1) {
    double tolerance = time_tolerance(t);
    if (t < tN - tolerance) return 1;
    return t < T1 - tolerance ? 2 : 3;
}

int grid_events(const double *times, int samples, double T1, double Tf, double *events) {
    int count = 0, i, j;
    for (i = 0; i < samples + 2; i++) {
        double value = i < samples ? times[i] : i == samples ? T1 : Tf;
        for (j = count; j > 0 && events[j - 1] > value; j--) events[j] = events[j - 1];
        events[j] = value;
        count++;
    }
    for (i = 1, j = 1; i < count; i++)
        if (events[i] != events[j - 1]) events[j++] = events[i];
    return count ? j : 0;
}

static double steps_between(double start, double stop, double h) { return ceil((stop - start) / h - TIME_TOLERANCE); }

double grid_most_steps(const double *events, int count, double h, int *segment) {
    double most = 1.0;
    int s;
    *segment = 0;
    for (s = 0; s + 1 < count; s++) {
        double steps = steps_between(events[s], events[s + 1], h);
        if (!(steps <= most)) most = steps, *segment = s; /* a NaN is more than any grid holds */
    }
    return most;
}

/* the number of steps between two events: the last one shortened to land on the second (at most GRID_MAX_STEPS,
   and no cast of what the type cannot hold; long long: a long is 32 bits on Windows) */
static long long segment_steps(double start, double stop, double h) {
    double count = steps_between(start, stop, h);
    if (!(count < (double)GRID_MAX_STEPS)) return GRID_MAX_STEPS;
    return count < 1 ? 1 : (long long)count;
}

/* point j of the segment from events[s]: events[s] + h j, and the next event for j = steps */
static double point_at(const double *events, double h, int s, long long steps, long long j) {
    return j <= 0 ? events[s] : j >= steps ? events[s + 1] : events[s] + h * (double)j;
}

void grid_locate(const double *events, int count, double h, double t, double *point, double *step) {
    double values[5], following[5];
    int last[5], n = 0, i, s = 0, index = -1;
    long long steps, j0, j;
    if (count == 0) {
        *point = t, *step = h;
        return;
    }
    if (count == 1) {
        values[0] = events[0], following[0] = events[0] + h, last[0] = 1, n = 1;
    } else {
        while (s + 1 < count - 1 && events[s + 1] <= t) s++;
        steps = segment_steps(events[s], events[s + 1], h);
        /* the index of the point below t; beyond three steps outside the segment no candidate is in it, so bounding
           it there gives the same points, and a cast of any t (far, infinite or not a number) is defined */
        j0 = (long long)fmax(-3.0, fmin(floor((t - events[s]) / h), (double)steps + 3.0));
        for (j = j0 - 1; j <= j0 + 2; j++) {
            if (j < 0 || j > steps) continue;
            values[n] = point_at(events, h, s, steps, j);
            last[n] = (s + 1 == count - 1 && j == steps);
            following[n] = last[n] ? values[n] + h
                         : j + 1 <= steps ? point_at(events, h, s, steps, j + 1)
                                          : point_at(events, h, s + 1, segment_steps(events[s + 1], events[s + 2], h), 1);
            n++;
        }
    }
    for (i = 0; i < n; i++)
        if (values[i] >= t) {
            index = i;
            break;
        }
    /* the point below t, then the first point at or above it (numpy.searchsorted's neighbours) */
    for (i = (index < 0 ? n - 1 : index - 1); i <= (index < 0 ? n - 1 : index); i++)
        if (i >= 0 && same_time(values[i], t)) {
            *point = values[i];
            *step = last[i] ? h : following[i] - values[i];
            return;
        }
    *point = t;
    *step = index < 0 ? h : values[index] - t;
}

double interpolate(double x, const double *xs, const double *ys, int count, int stride) {
    int low = 0, high = count - 1;
    double slope, value;
    if (x <= xs[0]) return ys[0];
    if (x >= xs[count - 1]) return ys[(size_t)(count - 1) * stride];
    while (high - low > 1) { /* xs[low] <= x < xs[high] */
        int middle = (low + high) / 2;
        if (xs[middle] <= x) low = middle;
        else high = middle;
    }
    if (xs[low] == x) return ys[(size_t)low * stride];
    slope = (ys[(size_t)high * stride] - ys[(size_t)low * stride]) / (xs[high] - xs[low]);
    value = slope * (x - xs[low]) + ys[(size_t)low * stride];
    if (isnan(value)) value = slope * (x - xs[high]) + ys[(size_t)high * stride];
    return value;
}
