// kit_track: the track geometry of the kit's robot (part of kit_scr.so).
//
// - cast_ray: the SCR track rangefinders, exactly: a ray is followed through
//   TORCS's own segments (straight edges, arcs about the segment's centre),
//   crossing from segment to segment through their start and end lines;
// - march_ray: the same distance by brute force (2 cm steps and robottools'
//   RtTrackGlobal2Local), to check cast_ray (KIT_SCR_CHECK_RAYS=1);
// - dump_centreline: the track's centreline as points every `step` metres, for
//   plots of the track (KIT_SCR_TRACK_DUMP, environment/torcs/tracks.py).
#include <math.h>
#include <stdio.h>

#include <robottools.h>
#include <track.h>

#include "kit_track.h"

namespace {

using kit::V2;

double cross(V2 a, V2 b) { return a.x * b.y - a.y * b.x; }

// t > eps where p + t d crosses the line segment a-b, or -1.
double ray_segment(V2 p, V2 d, V2 a, V2 b) {
    V2 e = {b.x - a.x, b.y - a.y};
    double den = cross(d, e);
    if (fabs(den) < 1e-12) return -1;
    V2 ap = {a.x - p.x, a.y - p.y};
    double t = cross(ap, e) / den;
    double u = cross(ap, d) / den;
    if (u < -1e-9 || u > 1 + 1e-9 || t <= 1e-7) return -1;
    return t;
}

double wrap_2pi(double a) {
    a = fmod(a, 2 * M_PI);
    return a < 0 ? a + 2 * M_PI : a;
}

// First t > eps where p + t d (d unit) meets the arc of radius r around c that
// starts at polar angle phi0 and sweeps `arc` rad (counter-clockwise if ccw), or -1.
double ray_arc(V2 p, V2 d, V2 c, double r, double phi0, double arc, bool ccw) {
    V2 pc = {p.x - c.x, p.y - c.y};
    double b = d.x * pc.x + d.y * pc.y;
    double q = pc.x * pc.x + pc.y * pc.y - r * r;
    double disc = b * b - q;
    if (disc < 0) return -1;
    double s = sqrt(disc);
    double roots[2] = {-b - s, -b + s};
    for (int i = 0; i < 2; i++) {
        double t = roots[i];
        if (t <= 1e-7) continue;
        double phi = atan2(pc.y + t * d.y, pc.x + t * d.x);
        double delta = ccw ? wrap_2pi(phi - phi0) : wrap_2pi(phi0 - phi);
        if (delta <= arc + 1e-9 || delta >= 2 * M_PI - 1e-9) return t;
    }
    return -1;
}

V2 v2(const t3Dd &v) { return V2{v.x, v.y}; }

}  // namespace

namespace kit {

// Distance from p along heading h to the edge of the track's main road (not the
// sides), walking from segment to segment through their start and end lines.
double cast_ray(tTrackSeg *seg, V2 p, double h, double range) {
    V2 d = {cos(h), sin(h)};
    double travelled = 0;
    enum { NONE, START, END } entered = NONE;
    for (int iter = 0; iter < 2000 && seg; iter++) {
        V2 sl = v2(seg->vertex[TR_SL]), sr = v2(seg->vertex[TR_SR]);
        V2 el = v2(seg->vertex[TR_EL]), er = v2(seg->vertex[TR_ER]);
        double t_side = -1, t;
        if (seg->type == TR_STR) {
            t = ray_segment(p, d, sl, el);
            if (t > 0) t_side = t;
            t = ray_segment(p, d, sr, er);
            if (t > 0 && (t_side < 0 || t < t_side)) t_side = t;
        } else {
            V2 c = {seg->center.x, seg->center.y};
            bool ccw = seg->type == TR_LFT;
            double phi0 = atan2(sl.y - c.y, sl.x - c.x);
            double rl = hypot(sl.x - c.x, sl.y - c.y), rr = hypot(sr.x - c.x, sr.y - c.y);
            t = ray_arc(p, d, c, rl, phi0, seg->arc, ccw);
            if (t > 0) t_side = t;
            t = ray_arc(p, d, c, rr, phi0, seg->arc, ccw);
            if (t > 0 && (t_side < 0 || t < t_side)) t_side = t;
        }
        double t_end = entered == END ? -1 : ray_segment(p, d, el, er);
        double t_start = entered == START ? -1 : ray_segment(p, d, sl, sr);
        double best = t_side;
        int which = 0;  // 0 side, 1 end, 2 start
        if (t_end > 0 && (best < 0 || t_end < best)) best = t_end, which = 1;
        if (t_start > 0 && (best < 0 || t_start < best)) best = t_start, which = 2;
        if (best < 0) return travelled < range ? travelled : range;  // numerically lost
        if (travelled + best >= range) return range;
        if (which == 0) return travelled + best;
        travelled += best;
        p = V2{p.x + best * d.x, p.y + best * d.y};
        if (which == 1) {
            seg = seg->next;
            entered = START;
        } else {
            seg = seg->prev;
            entered = END;
        }
    }
    return range;
}

// The same distance by brute force, for checks (KIT_SCR_CHECK_RAYS=1): march in
// 2 cm steps and ask robottools whether the point is still on the main road.
double march_ray(tTrackSeg *seg, V2 p, double h, double range) {
    const double step = 0.02;
    tTrkLocPos lp;
    for (double t = step; t <= range; t += step) {
        RtTrackGlobal2Local(seg, (tdble)(p.x + t * cos(h)), (tdble)(p.y + t * sin(h)), &lp, TR_LPOS_MAIN);
        seg = lp.seg;
        if (fabs(lp.toMiddle) > lp.seg->width / 2) return t - step / 2;
    }
    return range;
}

// The centreline of the main road, from the start line on: one line "x y z dist width"
// every `step` metres (dist from the start line, along the centreline), after a
// "# track NAME length L segments N width W" header. Straight segments interpolate
// the middles of their start and end lines; arcs turn the start middle about the
// segment's centre (counter-clockwise for left turns). The last point is one step
// before the start line; the polyline closes on the first point.
bool dump_centreline(tTrack *track, const char *path, double step) {
    FILE *f = fopen(path, "w");
    if (!f) return false;
    fprintf(f, "# track %s length %.6f segments %d width %.6f\n", track->internalname ? track->internalname : "?",
            track->length, track->nseg, track->width);
    tTrackSeg *first = track->seg->next;  // track->seg is the last segment
    tTrackSeg *seg = first;
    for (int k = 0; k < track->nseg; k++, seg = seg->next) {
        const t3Dd &sl = seg->vertex[TR_SL], &sr = seg->vertex[TR_SR];
        const t3Dd &el = seg->vertex[TR_EL], &er = seg->vertex[TR_ER];
        double x0 = (sl.x + sr.x) / 2, y0 = (sl.y + sr.y) / 2, z0 = (sl.z + sr.z) / 2;
        double x1 = (el.x + er.x) / 2, y1 = (el.y + er.y) / 2, z1 = (el.z + er.z) / 2;
        int n = (int)ceil(seg->length / step - 1e-9);
        if (n < 1) n = 1;
        for (int i = 0; i < n; i++) {
            double u = (double)i / n, x, y;
            if (seg->type == TR_STR) {
                x = x0 + u * (x1 - x0);
                y = y0 + u * (y1 - y0);
            } else {
                double a = (seg->type == TR_LFT ? 1 : -1) * u * seg->arc;
                double dx = x0 - seg->center.x, dy = y0 - seg->center.y;
                x = seg->center.x + dx * cos(a) - dy * sin(a);
                y = seg->center.y + dx * sin(a) + dy * cos(a);
            }
            fprintf(f, "%.6f %.6f %.6f %.6f %.6f\n", x, y, z0 + u * (z1 - z0),
                    seg->lgfromstart + u * seg->length, seg->width);
        }
    }
    return fclose(f) == 0;
}

}  // namespace kit
