// kit_protocol.h: the SCR text of the kit's robot (kit_protocol.cpp).
#pragma once

namespace kit {

const int N_TRACK = 19;                   // track rangefinders
extern const double DEFAULT_ANGLES[N_TRACK];  // their angles when the client names none

// An SCR action; accel_max (the "accelmax" field) caps the throttle, also a robot's.
struct Action {
    double accel = 0, brake = 0, clutch = 0, steer = 0, focus = 0, accel_max = 1;
    int gear = 0, meta = 0;
};

// "ID(init a1 .. a19)" -> true and the angles (defaults unless exactly 19 numbers).
bool parse_init(const char *text, double *angles);

double clip(double v, double lo, double hi);

// Apply "(name value)" groups over the previous action; unknown names are ignored.
void parse_action(const char *text, Action *a);

// " v" with 7 significant digits written at o; returns the end.
char *format_number(char *o, double v);

}  // namespace kit
