// kit_delegate.h: a TORCS robot that drives the kit's car while kit_scr observes (kit_delegate.cpp).
#pragma once

#include <robot.h>

namespace kit {

// Load robot module `name` from `so` (its entry function has the module's name) and take
// its interface for `index`, as TORCS's race engine would. Null on failure, with `error` set.
tRobotItf *delegate_load(const char *so, const char *name, int index, char *error, int cap);

// The loaded delegate, or null.
tRobotItf *delegate();

// The delegate's index (the one its functions are called with).
int delegate_index();

// Remove what the robot has written into the local folder (drivers/NAME), before a race.
void delegate_forget();

// Call the module's NAMEShut (if any) and unload it.
void delegate_unload();

}  // namespace kit
