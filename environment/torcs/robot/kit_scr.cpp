// kit_scr: the kit's TORCS 1.3.7 robot, an SCR (Simulated Car Racing) server over UDP.
//
// One TORCS process races one kit_scr car. The robot binds 127.0.0.1:PORT and
// speaks the SCR protocol in lockstep with one client:
//   client -> ID(init a1 .. a19)          robot -> ***identified***
//   robot  -> sensor message (every 20 ms of simulated time, the robot period)
//   client -> (accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)
// Every sensor value is computed here from TORCS's own structures (tCarElt,
// tTrackSeg, robottools); see environment/torcs/README.md for each field.
//
// Episode ends: (meta 1) -> ***restart***; a long client silence or the end of
// the race -> ***shutdown***. In both cases the robot closes its socket and
// ends the race (s->_raceState = RM_RACE_ENDED). Text mode: the TORCS process
// then exits and the kit's launcher starts a fresh one on the same port (a
// fresh process is an exact new episode, ~0.05 s). Pixel mode: the preloaded
// kit_hook restarts a (meta 1) race in place (the "Restart Race" steps) and
// exits the process otherwise.
//
// Settings (environment variables; the port can also come from the robot xml,
// attribute "port" of Robots/index/0):
//   KIT_SCR_PORT              UDP port (default: xml, else 3001)
//   KIT_SCR_ACTION_TIMEOUT    s to wait for each action; then the last one is kept (1.0)
//   KIT_SCR_CLIENT_TIMEOUT    s of client silence after which the race ends (30)
//   KIT_SCR_IDENTIFY_TIMEOUT  s to wait for a client's ID(init ...) (300)
//   KIT_SCR_VISION            1: send the 64x64 frame as the img field (pixel mode)
//   KIT_SCR_READY_FD          file descriptor to write "READY <port>\n" to once bound
//   KIT_SCR_PRESTART          1: also talk during the 2 s countdown (default 0: the
//                             car is held and the first message is at t = 0)
//   KIT_SCR_CHECK_RAYS        1: check every track ray against a 2 cm march (slow)
//   KIT_SCR_DRIVER            MODULE: that TORCS robot drives the car ("pass-through",
//                             kit_delegate.cpp), with KIT_SCR_DRIVER_INDEX (its index)
//                             and KIT_SCR_DRIVER_SO (its library); the client observes
//                             (its action's accelmax caps the robot's throttle)
//   KIT_SCR_TRACK_DUMP        a file: write the track's centreline there at newTrack
//                             (kit_track.cpp); KIT_SCR_TRACK_DUMP_ONLY=1 then exits
//
// The action may also hold (accelmax m): the throttle is capped at m in [0, 1] (1 if
// never sent); in pass-through mode the robot's own command is capped. Pass-through
// messages also carry the robot's commands: (steerCmd)(accelCmd)(brakeCmd)(gearCmd).
#include <arpa/inet.h>
#include <dlfcn.h>
#include <stdarg.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <GL/gl.h>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include "kit_delegate.h"
#include "kit_protocol.h"
#include "kit_track.h"

namespace {

using kit::Action;
using kit::DEFAULT_ANGLES;
using kit::N_TRACK;
using kit::V2;
using kit::clip;
using kit::parse_action;
using kit::parse_init;
using kit::cast_ray;
using kit::march_ray;

const int N_FOCUS = 5;
const int N_OPP = 36;
const double RANGE = 200.0;         // rangefinder range, m
const int IMG = 64;                 // img side, pixels
const double DEG = M_PI / 180.0;

double env_num(const char *name, double dflt) {
    const char *v = getenv(name);
    if (!v || !*v) return dflt;
    char *end = 0;
    double x = strtod(v, &end);
    return (end && end != v) ? x : dflt;
}

double wall_clock() {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

struct Robot {
    int port = 3001;
    double action_timeout = 1.0, client_timeout = 30.0, identify_timeout = 300.0;
    bool vision = false, prestart = false;
    int ready_fd = -1;

    int sock = -1;
    sockaddr_in client;
    bool identified = false;
    bool ended = false;        // the race was ended by the robot (or a goodbye was sent)
    bool goodbye_sent = false;
    double last_heard = 0;     // wall clock of the client's last datagram
    double angles[N_TRACK];
    Action action;
    tTrack *track = 0;
    long ticks = 0;
    double build_seconds = 0;  // time spent building sensor messages
    bool check_rays = false;    // KIT_SCR_CHECK_RAYS: compare with march_ray
    double ray_gap = 0;        // the largest difference found, m
    char *msg = 0;             // sensor message buffer
    size_t msg_cap = 0;
    unsigned char pixels[IMG * IMG * 3 * 4];
};

Robot R;

void log_line(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void log_line(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "kit_scr[%d]: ", R.port);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
}

// ------------------------------------------------------------------ socket

bool open_socket() {
    R.sock = socket(AF_INET, SOCK_DGRAM, 0);
    if (R.sock < 0) {
        log_line("socket: %s", strerror(errno));
        return false;
    }
    int one = 1;
    setsockopt(R.sock, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    int big = 1 << 20;
    setsockopt(R.sock, SOL_SOCKET, SO_SNDBUF, &big, sizeof big);
    sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)R.port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);  // 127.0.0.1 only
    if (bind(R.sock, (sockaddr *)&a, sizeof a) < 0) {
        log_line("bind 127.0.0.1:%d: %s", R.port, strerror(errno));
        close(R.sock);
        R.sock = -1;
        return false;
    }
    char ready[64];
    int n = snprintf(ready, sizeof ready, "READY %d\n", R.port);
    if (R.ready_fd >= 0) {
        if (write(R.ready_fd, ready, n) != n) log_line("could not write the ready line");
        close(R.ready_fd);
        R.ready_fd = -1;
        unsetenv("KIT_SCR_READY_FD");  // a restart in place reloads the robot: write it once
    }
    log_line("READY udp://127.0.0.1:%d", R.port);
    return true;
}

void close_socket() {
    if (R.sock >= 0) close(R.sock);
    R.sock = -1;
}

void send_text(const char *text, size_t n) {
    if (R.sock < 0 || !R.identified) return;
    sendto(R.sock, text, n, 0, (sockaddr *)&R.client, sizeof R.client);
}

void send_str(const char *text) { send_text(text, strlen(text)); }

// Wait at most `timeout` s for one datagram; its length, 0 on timeout, -1 on error.
// `from` receives the sender.
int receive(char *buf, int cap, double timeout, sockaddr_in *from) {
    if (R.sock < 0) return -1;
    pollfd p = {R.sock, POLLIN, 0};
    int ms = (int)ceil(timeout * 1000.0);
    int r = poll(&p, 1, ms < 0 ? 0 : ms);
    if (r <= 0) return (r == 0 || errno == EINTR) ? 0 : -1;
    socklen_t len = sizeof *from;
    int n = (int)recvfrom(R.sock, buf, cap - 1, 0, (sockaddr *)from, &len);
    if (n < 0) return (errno == EINTR || errno == EAGAIN) ? 0 : -1;
    while (n > 0 && (buf[n - 1] == '\0' || buf[n - 1] == '\n' || buf[n - 1] == ' ')) n--;
    buf[n] = '\0';
    return n > 0 ? n : 0;
}

// ------------------------------------------------------------------ sensor message

struct Writer {
    void reserve(size_t extra) {
        if (len + extra + 1 > R.msg_cap) {
            R.msg_cap = (len + extra + 1) * 2;
            R.msg = (char *)realloc(R.msg, R.msg_cap);
        }
    }
    size_t len = 0;
    void raw(const char *s) {
        size_t n = strlen(s);
        reserve(n);
        memcpy(R.msg + len, s, n + 1);
        len += n;
    }
    void num(double v) {  // " v" with 7 significant digits, as %.7g but faster
        reserve(40);
        len = kit::format_number(R.msg + len, v) - R.msg;
    }
    void field(const char *name, const double *v, int n) {
        reserve(strlen(name) + 2);
        len += sprintf(R.msg + len, "(%s", name);
        for (int i = 0; i < n; i++) num(v[i]);
        raw(")");
    }
    void field1(const char *name, double v) { field(name, &v, 1); }
};

// The last rendered frame (pixel mode): 64x64 RGB, top row first.
bool read_frame() {
    typedef void (*SizeFn)(int *, int *, int *, int *);
    static SizeFn size_fn = (SizeFn)dlsym(RTLD_DEFAULT, "GfScrGetSize");
    int sw = IMG, sh = IMG, vw = IMG, vh = IMG;
    if (size_fn) size_fn(&sw, &sh, &vw, &vh);
    int x0 = (sw - vw) / 2, y0 = (sh - vh) / 2;
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glPixelStorei(GL_PACK_ROW_LENGTH, 0);
    glReadBuffer(GL_BACK);
    if (vw == IMG && vh == IMG) {
        glReadPixels(x0, y0, IMG, IMG, GL_RGB, GL_UNSIGNED_BYTE, R.pixels);
    } else {  // a larger viewport: nearest-neighbour sample of 64x64 pixels
        static unsigned char *big = 0;
        static int big_n = 0;
        if (big_n < vw * vh * 3) {
            big_n = vw * vh * 3;
            big = (unsigned char *)realloc(big, big_n);
        }
        glReadPixels(x0, y0, vw, vh, GL_RGB, GL_UNSIGNED_BYTE, big);
        for (int r = 0; r < IMG; r++)
            for (int c = 0; c < IMG; c++)
                memcpy(R.pixels + (r * IMG + c) * 3,
                       big + ((r * vh / IMG) * vw + c * vw / IMG) * 3, 3);
    }
    return glGetError() == GL_NO_ERROR;
}

void add_image(Writer &w) {
    static char table[256][4];
    static bool init = false;
    if (!init) {
        for (int i = 0; i < 256; i++) snprintf(table[i], 4, "%d", i);
        init = true;
    }
    read_frame();
    w.reserve(IMG * IMG * 3 * 4 + 8);
    char *o = R.msg + w.len;
    memcpy(o, "(img", 4);
    o += 4;
    for (int r = 0; r < IMG; r++) {
        // glReadPixels gives the bottom row first; send the top row first
        const unsigned char *row = R.pixels + (IMG - 1 - r) * IMG * 3;
        for (int k = 0; k < IMG * 3; k++) {
            *o++ = ' ';
            const char *s = table[row[k]];
            while (*s) *o++ = *s++;
        }
    }
    *o++ = ')';
    *o = '\0';
    w.len = o - R.msg;
}

void build_message(Writer &w, tCarElt *car, tSituation *s) {
    tTrkLocPos &pos = car->_trkPos;
    tTrackSeg *seg = pos.seg;
    double half = seg->width / 2.0;
    double track_pos = pos.toMiddle / half;
    bool on_track = fabs(track_pos) <= 1.0;
    double yaw = car->_yaw;
    V2 p = {car->_pos_X, car->_pos_Y};

    double angle = RtTrackSideTgAngleL(&pos) - yaw;
    NORM_PI_PI(angle);

    double track[N_TRACK], focus[N_FOCUS], opp[N_OPP], spin[4];
    for (int i = 0; i < N_TRACK; i++)
        track[i] = on_track ? cast_ray(seg, p, yaw - R.angles[i] * DEG, RANGE) : -1.0;
    for (int i = 0; i < N_FOCUS; i++) {
        double a = R.action.focus + (i - 2);
        focus[i] = (on_track && a >= -90 && a <= 90) ? cast_ray(seg, p, yaw - a * DEG, RANGE) : -1.0;
    }
    for (int i = 0; i < N_OPP; i++) opp[i] = RANGE;
    for (int j = 0; j < s->_ncars; j++) {
        tCarElt *o = s->cars[j];
        if (o == car || (o->_state & RM_CAR_STATE_NO_SIMU)) continue;
        double dx = o->_pos_X - p.x, dy = o->_pos_Y - p.y, dist = hypot(dx, dy);
        if (dist >= RANGE) continue;
        double rel = yaw - atan2(dy, dx);  // clockwise from the heading, like the rangefinders
        NORM_PI_PI(rel);
        int k = (int)floor((rel + M_PI) / (10 * DEG));
        k = k < 0 ? 0 : (k >= N_OPP ? N_OPP - 1 : k);
        if (dist < opp[k]) opp[k] = dist;
    }
    for (int i = 0; i < 4; i++) spin[i] = car->_wheelSpinVel(i);
    if (R.check_rays && on_track) {  // the largest gap to the brute-force distances
        for (int i = 0; i < N_TRACK; i++) {
            double m = march_ray(seg, p, yaw - R.angles[i] * DEG, RANGE);
            double gap = fabs(m - track[i]);
            if (gap > R.ray_gap) R.ray_gap = gap;
        }
    }

    w.len = 0;
    w.reserve(2048);
    R.msg[0] = '\0';
    w.field1("angle", angle);
    w.field1("curLapTime", car->_curLapTime);
    w.field1("damage", car->_dammage);
    w.field1("distFromStart", car->_distFromStartLine);
    w.field1("distRaced", car->_distRaced);
    w.field("focus", focus, N_FOCUS);
    w.field1("fuel", car->_fuel);
    w.field1("gear", car->_gear);
    w.field1("lastLapTime", car->_lastLapTime);
    w.field("opponents", opp, N_OPP);
    w.field1("racePos", car->_pos);
    w.field1("rpm", car->_enginerpm * 30.0 / M_PI);  // rad/s -> revolutions per minute
    w.field1("speedX", car->_speed_x * 3.6);
    w.field1("speedY", car->_speed_y * 3.6);
    w.field1("speedZ", car->_speed_z * 3.6);
    w.field("track", track, N_TRACK);
    w.field1("trackPos", track_pos);
    w.field("wheelSpinVel", spin, 4);
    w.field1("z", car->_pos_Z - RtTrackHeightL(&pos));
    w.field1("lap", car->_laps);
    w.field1("time", s->currentTime);
    if (kit::delegate()) {  // pass-through: the robot's own commands of this step
        w.field1("steerCmd", car->_steerCmd);
        w.field1("accelCmd", car->_accelCmd);
        w.field1("brakeCmd", car->_brakeCmd);
        w.field1("gearCmd", car->_gearCmd);
    }
    if (R.vision) add_image(w);
}

// ------------------------------------------------------------------ race control

void end_race(tSituation *s, const char *goodbye, const char *why) {
    if (goodbye && !strcmp(goodbye, "***restart***")) {
        // pixel mode: the preloaded kit_hook restarts the race in place (text mode: none)
        typedef void (*Request)();
        Request request = (Request)dlsym(RTLD_DEFAULT, "kit_hook_request_restart");
        if (request) request();
    }
    if (!R.goodbye_sent && goodbye) send_str(goodbye);
    R.goodbye_sent = true;
    close_socket();  // a new process binds the port for the next episode
    if (!R.ended) log_line("ending the race after %ld ticks: %s", R.ticks, why);
    R.ended = true;
    s->_raceState = RM_RACE_ENDED;
}

bool identify(tSituation *s) {
    char buf[4096];
    sockaddr_in from;
    double deadline = wall_clock() + R.identify_timeout;
    while (wall_clock() < deadline) {
        int n = receive(buf, sizeof buf, 0.5, &from);
        if (n < 0) break;
        if (n == 0) continue;
        if (parse_init(buf, R.angles)) {
            // a client repeats its init until answered: drop the copies already queued
            char junk[256];
            while (recv(R.sock, junk, sizeof junk, MSG_DONTWAIT) > 0) {
            }
            R.client = from;
            R.identified = true;
            R.last_heard = wall_clock();
            send_str("***identified***");
            return true;
        }
    }
    end_race(s, 0, "no client identified itself in time");
    return false;
}

void hold(tCarElt *car) {
    car->_accelCmd = 0;
    car->_brakeCmd = 1;
    car->_clutchCmd = 1;
    car->_steerCmd = 0;
    car->_gearCmd = 0;
}

void apply(tCarElt *car) {
    const Action &a = R.action;
    if (!kit::delegate()) {  // pass-through: the robot has set the commands
        car->_accelCmd = (tdble)a.accel;
        car->_brakeCmd = (tdble)a.brake;
        car->_clutchCmd = (tdble)a.clutch;
        car->_steerCmd = (tdble)a.steer;
        car->_gearCmd = a.gear;
    }
    if (a.accel_max < 1 && car->_accelCmd > a.accel_max) car->_accelCmd = (tdble)a.accel_max;
}

// ------------------------------------------------------------------ robot interface

void new_track(int, tTrack *track, void *car_handle, void **car_settings, tSituation *s) {
    R.track = track;
    const char *dump = getenv("KIT_SCR_TRACK_DUMP");
    if (dump && *dump) {
        bool ok = kit::dump_centreline(track, dump, env_num("KIT_SCR_TRACK_STEP", 1.0));
        fprintf(stderr, "kit_scr: track centreline %s %s\n", ok ? "written to" : "NOT written to", dump);
        if (env_num("KIT_SCR_TRACK_DUMP_ONLY", 0) != 0) exit(ok ? 0 : 5);
    }
    *car_settings = 0;  // the car's default setup, or the robot's own for this track
    if (tRobotItf *d = kit::delegate()) {
        kit::delegate_forget();  // every race from the same state (bt learns into its folder)
        d->rbNewTrack(kit::delegate_index(), track, car_handle, car_settings, s);
    }
}

void new_race(int, tCarElt *car, tSituation *s) {
    const char *sect = "Robots/index/0";
    int xml_port = (int)GfParmGetNum(car->_paramsHandle, sect, "port", 0, 3001);
    R.port = (int)env_num("KIT_SCR_PORT", xml_port);
    R.action_timeout = env_num("KIT_SCR_ACTION_TIMEOUT", 1.0);
    R.client_timeout = env_num("KIT_SCR_CLIENT_TIMEOUT", 30.0);
    R.identify_timeout = env_num("KIT_SCR_IDENTIFY_TIMEOUT", 300.0);
    R.vision = env_num("KIT_SCR_VISION", 0) != 0;
    R.prestart = env_num("KIT_SCR_PRESTART", 0) != 0;
    R.check_rays = env_num("KIT_SCR_CHECK_RAYS", 0) != 0;
    R.ray_gap = 0;
    R.ready_fd = (int)env_num("KIT_SCR_READY_FD", -1);
    for (int i = 0; i < N_TRACK; i++) R.angles[i] = DEFAULT_ANGLES[i];
    R.identified = R.ended = R.goodbye_sent = false;
    R.action = Action();
    R.ticks = 0;
    R.build_seconds = 0;
    if (!open_socket()) exit(3);  // the launcher reports the bind error from stderr
    if (tRobotItf *d = kit::delegate()) d->rbNewRace(kit::delegate_index(), car, s);
}

void drive(int, tCarElt *car, tSituation *s) {
    if (R.ended) {
        hold(car);
        s->_raceState = RM_RACE_ENDED;
        return;
    }
    if (!R.identified && !identify(s)) {
        hold(car);
        return;
    }
    tRobotItf *d = kit::delegate();
    if (d) d->rbDrive(kit::delegate_index(), car, s);  // pass-through: the robot drives
    if (s->currentTime < 0 && !R.prestart) {
        if (!d) hold(car);
        return;
    }
    Writer w;
    double t_build = wall_clock();
    build_message(w, car, s);
    R.build_seconds += wall_clock() - t_build;
    send_text(R.msg, w.len);
    R.ticks++;

    char buf[8192];
    sockaddr_in from;
    double start = wall_clock();
    for (;;) {
        double left = R.action_timeout - (wall_clock() - start);
        int n = left > 0 ? receive(buf, sizeof buf, left, &from) : 0;
        if (n < 0) {
            end_race(s, 0, "socket error");
            hold(car);
            return;
        }
        if (n == 0) {  // no action in time: keep the last one
            if (wall_clock() - R.last_heard > R.client_timeout) {
                end_race(s, "***shutdown***", "the client fell silent");
                hold(car);
                return;
            }
            break;
        }
        if (from.sin_port != R.client.sin_port || from.sin_addr.s_addr != R.client.sin_addr.s_addr) {
            double angles[N_TRACK];
            if (!parse_init(buf, angles)) continue;  // a stranger's datagram
            R.client = from;                          // a new client takes over
        }
        R.last_heard = wall_clock();
        if (parse_init(buf, R.angles)) {  // identified again mid-race: answer, resend
            send_str("***identified***");
            send_text(R.msg, w.len);
            continue;
        }
        parse_action(buf, &R.action);
        break;
    }
    if (R.action.meta) {
        end_race(s, "***restart***", "the client asked for a restart (meta 1)");
        hold(car);
        return;
    }
    apply(car);
}

int pit_cmd(int, tCarElt *car, tSituation *s) {
    tRobotItf *d = kit::delegate();
    return (d && d->rbPitCmd) ? d->rbPitCmd(kit::delegate_index(), car, s) : ROB_PIT_IM;
}

void end_race_cb(int, tCarElt *car, tSituation *s) {
    tRobotItf *d = kit::delegate();
    if (d && d->rbEndRace) d->rbEndRace(kit::delegate_index(), car, s);
}

void shutdown_cb(int) {
    tRobotItf *d = kit::delegate();
    if (d && d->rbShutdown) d->rbShutdown(kit::delegate_index());
    if (!R.goodbye_sent) send_str("***shutdown***");  // the race is over
    R.goodbye_sent = true;
    close_socket();
    log_line("shutdown after %ld ticks (%.1f us per sensor message)", R.ticks,
             R.ticks ? 1e6 * R.build_seconds / R.ticks : 0.0);
    if (R.check_rays) log_line("track rangefinders: largest gap to the marched distance %.4f m", R.ray_gap);
}

// KIT_SCR_DRIVER: load the robot that drives in pass-through mode (exit 4 if it cannot).
void load_delegate() {
    const char *name = getenv("KIT_SCR_DRIVER");
    if (!name || !*name) return;
    const char *so = getenv("KIT_SCR_DRIVER_SO");
    int index = (int)env_num("KIT_SCR_DRIVER_INDEX", 0);
    char error[512];
    if (!so || !kit::delegate_load(so, name, index, error, sizeof error)) {
        fprintf(stderr, "kit_scr: pass-through driver %s %d: %s\n", name, index,
                so ? error : "KIT_SCR_DRIVER_SO is not set");
        exit(4);
    }
    fprintf(stderr, "kit_scr: pass-through: %s %d drives, the client observes\n", name, index);
}

int init_robot(int index, void *pt) {
    load_delegate();
    tRobotItf *itf = (tRobotItf *)pt;
    itf->rbNewTrack = new_track;
    itf->rbNewRace = new_race;
    itf->rbEndRace = end_race_cb;
    itf->rbDrive = drive;
    itf->rbPitCmd = pit_cmd;
    itf->rbShutdown = shutdown_cb;
    itf->index = index;
    return 0;
}

}  // namespace

extern "C" int kit_scr(tModInfo *info) {
    memset(info, 0, 10 * sizeof(tModInfo));
    info[0].name = strdup("kit_scr");
    info[0].desc = strdup("the kit's SCR server robot (UDP, lockstep)");
    info[0].fctInit = init_robot;
    info[0].gfId = ROB_IDENT;
    info[0].index = 0;
    return 0;
}

// Called by TORCS before it unloads the module: unload the pass-through robot too.
extern "C" int kit_scrShut() {
    kit::delegate_unload();
    return 0;
}
