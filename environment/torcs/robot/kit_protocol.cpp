// kit_protocol: the SCR text of the kit's robot (part of kit_scr.so): the client's
// init and action messages, and the numbers of the sensor message.
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "kit_protocol.h"

namespace kit {

const double DEFAULT_ANGLES[N_TRACK] = {-90, -75, -60, -45, -30, -20, -15, -10, -5, 0,
                                        5,   10,  15,  20,  30,  45,  60,  75,  90};

// "ID(init a1 .. a19)" -> true and the angles (defaults unless exactly 19 numbers).
bool parse_init(const char *text, double *angles) {
    const char *p = strstr(text, "(init");
    if (!p || strchr(text, '(') != p) return false;
    p += 5;
    double a[N_TRACK];
    int n = 0;
    while (*p && *p != ')') {
        char *end = 0;
        double v = strtod(p, &end);
        if (end == p) break;
        if (n < N_TRACK) a[n] = v;
        n++;
        p = end;
    }
    for (int i = 0; i < N_TRACK; i++) {
        double v = (n == N_TRACK && isfinite(a[i])) ? a[i] : DEFAULT_ANGLES[i];
        angles[i] = v < -90 ? -90 : (v > 90 ? 90 : v);
    }
    return true;
}

double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

// Apply "(name value)" groups over the previous action; unknown names are ignored.
void parse_action(const char *text, Action *a) {
    const char *p = text;
    while ((p = strchr(p, '(')) != 0) {
        p++;
        char name[16];
        int k = 0;
        while (*p && *p != ' ' && *p != ')' && k < 15) name[k++] = *p++;
        name[k] = '\0';
        char *end = 0;
        double v = strtod(p, &end);
        if (end == p || !isfinite(v)) continue;
        p = end;
        if (!strcmp(name, "accel")) a->accel = clip(v, 0, 1);
        else if (!strcmp(name, "brake")) a->brake = clip(v, 0, 1);
        else if (!strcmp(name, "clutch")) a->clutch = clip(v, 0, 1);
        else if (!strcmp(name, "steer")) a->steer = clip(v, -1, 1);
        else if (!strcmp(name, "focus")) a->focus = clip(v, -90, 90);
        else if (!strcmp(name, "gear")) a->gear = (int)lround(clip(v, -1, 6));
        else if (!strcmp(name, "meta")) a->meta = v >= 0.5 ? 1 : 0;
        else if (!strcmp(name, "accelmax")) a->accel_max = clip(v, 0, 1);
    }
}

// " v" with 7 significant digits (the text of %.7g, without its exponent form for
// ordinary magnitudes), written at o; returns the end. About 4x faster than snprintf.
char *format_number(char *o, double v) {
    *o++ = ' ';
    double a = fabs(v);
    if (!(a < 1e9) || (a < 1e-4 && a != 0)) {  // rare: large, tiny or not finite
        return o + snprintf(o, 36, "%.7g", v);
    }
    int int_digits = a < 1 ? 1 : (int)floor(log10(a)) + 1;
    int decimals = int_digits >= 7 ? 0 : 7 - int_digits;
    if (a < 1 && a != 0) decimals = 7 - (int)floor(log10(a)) - 1;  // 0.00xyz: 7 significant
    if (decimals > 10) decimals = 10;
    static const double P10[] = {1, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10};
    unsigned long long n = (unsigned long long)llround(a * P10[decimals]);
    while (decimals > 0 && n % 10 == 0) n /= 10, decimals--;  // no trailing zeros
    if (n == 0) {
        *o++ = '0';
        return o;
    }
    if (v < 0) *o++ = '-';
    char digits[24];
    int k = 0;
    for (; n || k <= decimals; n /= 10) digits[k++] = (char)('0' + n % 10);
    while (k > 0) {
        if (k == decimals) *o++ = '.';
        *o++ = digits[--k];
    }
    return o;
}

}  // namespace kit
