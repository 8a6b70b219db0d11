// kit_track.h: the kit robot's track geometry (kit_track.cpp).
#pragma once

#include <track.h>

namespace kit {

struct V2 {
    double x, y;
};

// Distance from p along heading h (rad) to the edge of the main road, at most range.
double cast_ray(tTrackSeg *seg, V2 p, double h, double range);

// The same by a 2 cm march through RtTrackGlobal2Local (for checks).
double march_ray(tTrackSeg *seg, V2 p, double h, double range);

// Write the centreline, a point every `step` m, to `path`; false if it cannot.
bool dump_centreline(tTrack *track, const char *path, double step);

}  // namespace kit
