// kit_hook: preloaded (LD_PRELOAD) into the graphical torcs-bin for the kit's pixel mode.
//
// Stock TORCS 1.3.7 has no flag that starts a graphical race (-r is text only),
// so this library, preloaded into the unmodified Debian binary, does four things
// by interposing exported functions (they are called through the PLT, so a
// preloaded definition wins; nothing of TORCS is rebuilt):
//
//  1. TorcsEntry()  (libclient): instead of the splash and the menus, start the
//     race of the file $KIT_HOOK_RACE once the window has had its first resize
//     (glutReshapeFunc is wrapped to see it; before it the view would be drawn
//     into a corner of the window).
//  2. ReUpdate()    (libraceengine): lockstep rendering. Each race is switched
//     from RM_DISP_MODE_NORMAL (wall-clock paced) to RM_DISP_MODE_CAPTURE with
//     deltaFrame = 0.02 s: one frame is rendered per 0.02 s of *simulated* time
//     (one robot period), however fast or slow the machine. The 2 s countdown
//     before the start is run in one call (one frame), as the car is held.
//  3. ReUpdate() again: when the robot has ended the race, either restart it in
//     place (the robot asked with kit_hook_request_restart(): the steps of the
//     "Restart Race" button) or exit the process (client gone, race over), so
//     the launcher starts a fresh one. TORCS's results screen is never shown.
//  4. GfImgWritePng() (libtgfclient): capture mode writes a PNG per frame;
//     under the hook that is a no-op.
//
// Settings: KIT_HOOK_RACE (race file, required), KIT_HOOK_DELTA_FRAME (0.02),
// KIT_HOOK_COUNTDOWN=1 renders the countdown frame by frame.
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <raceman.h>
#include <tgf.h>

extern tRmInfo *ReInfo;  // libraceengine.so

// TORCS functions called here (resolved in the process at run time)
void ssgInit();
void GfInitClient();
void ReInit();
void ReStartNewRace(void *);
void ReRaceCleanup();
extern "C" {
void glutTimerFunc(unsigned int ms, void (*fn)(int), int value);
void glutDisplayFunc(void (*fn)());
void glutSwapBuffers();
}

namespace {

bool g_reshaped = false;
bool g_restart = false;
int g_waited = 0;
void (*g_reshape)(int, int) = 0;

double env_num(const char *name, double dflt) {
    const char *v = getenv(name);
    return (v && *v) ? atof(v) : dflt;
}

void reshape_wrapper(int w, int h) {
    if (g_reshape) g_reshape(w, h);
    g_reshaped = true;
}

void start_race() {
    const char *race = getenv("KIT_HOOK_RACE");
    if (!race || !*race) {
        fprintf(stderr, "kit_hook: KIT_HOOK_RACE (the race file) is not set\n");
        _exit(2);
    }
    ReInit();
    void *params = GfParmReadFile(race, GFPARM_RMODE_STD);
    if (!params) {
        fprintf(stderr, "kit_hook: cannot read the race file %s\n", race);
        _exit(2);
    }
    ReInfo->params = params;
    const char *base = strrchr(race, '/');
    base = base ? base + 1 : race;
    char *name = strdup(base);
    char *dot = strstr(name, ".xml");
    if (dot) *dot = '\0';
    ReInfo->_reFilename = name;  // results go to <local>/results/<name>/
    ReInfo->_reName = GfParmGetStr(params, RM_SECT_HEADER, RM_ATTR_NAME, "kit race");
    ReInfo->_reState = RE_STATE_EVENT_INIT;
    fprintf(stderr, "kit_hook: starting the race of %s\n", race);
    ReStartNewRace(0);
}

void blank_display() {  // until the race's screen is active (freeglut wants a callback)
    glutSwapBuffers();
}

void poll_window(int) {
    // wait for the first resize (at most 2 s) before the race sets up its view
    if (g_reshaped || ++g_waited > 200) {
        start_race();
        return;
    }
    glutTimerFunc(10, poll_window, 0);
}

}  // namespace

extern "C" {

// The robot asks for an in-place restart before it ends the race.
void kit_hook_request_restart() { g_restart = true; }

// glutReshapeFunc is wrapped so that the hook sees the first resize.
void glutReshapeFunc(void (*fn)(int, int)) {
    typedef void (*Real)(void (*)(int, int));
    static Real real = (Real)dlsym(RTLD_NEXT, "glutReshapeFunc");
    g_reshape = fn;
    real(fn ? reshape_wrapper : 0);
}

}  // extern "C"

void TorcsEntry() {
    ssgInit();
    GfInitClient();
    glutDisplayFunc(blank_display);
    glutTimerFunc(10, poll_window, 0);
}

int GfImgWritePng(unsigned char *, const char *, int, int) { return 0; }

int ReUpdate() {
    typedef int (*Real)();
    static Real real = (Real)dlsym(RTLD_NEXT, "_Z8ReUpdatev");
    static double delta_frame = env_num("KIT_HOOK_DELTA_FRAME", 0.02);
    static bool countdown = env_num("KIT_HOOK_COUNTDOWN", 0) != 0;
    tRmMovieCapture *capture = &ReInfo->movieCapture;
    tSituation *s = ReInfo->s;

    if (ReInfo->_displayMode == RM_DISP_MODE_NORMAL) {  // a race (re)started: lockstep
        ReInfo->_displayMode = RM_DISP_MODE_CAPTURE;
        capture->enabled = 1;
        capture->state = 1;
        capture->deltaSimu = RCM_MAX_DT_SIMU;
        capture->outputBase = (char *)"/nonexistent";
    }
    if (ReInfo->_displayMode == RM_DISP_MODE_CAPTURE) {
        // the countdown (the car is held) in one frame, then one frame per deltaFrame
        capture->deltaFrame = (!countdown && s->currentTime < 0) ? -s->currentTime : delta_frame;
        capture->lastFrame = ReInfo->_reCurTime;
    }
    int mode = real();

    if (s->_raceState == RM_RACE_ENDED) {
        ReInfo->_displayMode = RM_DISP_MODE_NORMAL;  // so that the cleanup frees the car models
        if (g_restart) {                              // the "Restart Race" button's steps
            g_restart = false;
            ReRaceCleanup();
            s->_raceState = 0;
            ReInfo->_reState = RE_STATE_PRE_RACE;
            return RM_SYNC;
        }
        ReRaceCleanup();  // the robot says goodbye and closes its socket
        fflush(0);
        _exit(0);
    }
    return mode;
}
