// kit_delegate: "pass-through" driving for the kit's robot (part of kit_scr.so).
//
// With KIT_SCR_DRIVER=MODULE (and KIT_SCR_DRIVER_INDEX, KIT_SCR_DRIVER_SO), kit_scr
// loads another TORCS robot module (inferno, bt, ...) the way the race engine does
// (dlopen, the entry function named after the module, the interface of one index)
// and forwards every robot call to it: newTrack (so it loads its own setup for the
// track), newRace, drive, pitCmd, endRace and shutdown. The robot drives the kit's
// car exactly as it would drive its own car of the same model alone, while kit_scr
// reports the car's state over SCR at every robot step. The launcher checks that
// the robot's car at that index is the kit's car (car1-trb1).
//
// Robots may keep what they learn in the local folder (bt writes
// drivers/bt/N/race/TRACK.karma when a race ends and reads it at the next start);
// delegate_forget() removes the robot's local folder before each race, so every
// episode, also after a restart in place (pixel mode), starts from the same state.
#include <dlfcn.h>
#include <ftw.h>
#include <stdio.h>
#include <string.h>

#include <tgf.h>

#include "kit_delegate.h"

namespace {

void *g_lib = 0;
char g_name[64] = "";
int g_index = -1;
tRobotItf g_itf;
bool g_loaded = false;

}  // namespace

namespace kit {

tRobotItf *delegate_load(const char *so, const char *name, int index, char *error, int cap) {
    delegate_unload();
    g_lib = dlopen(so, RTLD_NOW);
    if (!g_lib) {
        snprintf(error, cap, "cannot load %s: %s", so, dlerror());
        return 0;
    }
    typedef int (*Entry)(tModInfo *);
    Entry entry = (Entry)dlsym(g_lib, name);
    if (!entry) {
        snprintf(error, cap, "%s has no entry function %s", so, name);
        delegate_unload();
        return 0;
    }
    static tModInfo info[MAX_MOD_ITF];
    memset(info, 0, sizeof info);
    if (entry(info) != 0) {
        snprintf(error, cap, "the entry function of %s failed", name);
        delegate_unload();
        return 0;
    }
    for (int k = 0; k < MAX_MOD_ITF; k++) {
        if (!info[k].fctInit || info[k].index != index) continue;
        memset(&g_itf, 0, sizeof g_itf);
        if (info[k].fctInit(index, &g_itf) != 0) break;
        snprintf(g_name, sizeof g_name, "%s", name);
        g_index = index;
        g_loaded = true;
        return &g_itf;
    }
    snprintf(error, cap, "robot %s has no interface with index %d", name, index);
    delegate_unload();
    return 0;
}

tRobotItf *delegate() { return g_loaded ? &g_itf : 0; }

namespace {
int remove_entry(const char *path, const struct stat *, int, struct FTW *) { return remove(path); }
}  // namespace

void delegate_forget() {
    if (!g_loaded || !g_name[0] || strchr(g_name, '/') || !strcmp(g_name, "kit_scr")) return;
    char path[1024];
    snprintf(path, sizeof path, "%sdrivers/%s", GetLocalDir(), g_name);
    nftw(path, remove_entry, 16, FTW_DEPTH | FTW_PHYS);  // nothing there: nothing to do
}

int delegate_index() { return g_index; }

void delegate_unload() {
    if (g_lib) {
        char shut[80];
        snprintf(shut, sizeof shut, "%sShut", g_name);
        typedef int (*Shut)();
        Shut fn = g_loaded ? (Shut)dlsym(g_lib, shut) : 0;
        if (fn) fn();
        dlclose(g_lib);
    }
    g_lib = 0;
    g_loaded = false;
    g_index = -1;
    g_name[0] = '\0';
}

}  // namespace kit
