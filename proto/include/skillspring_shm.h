/* The shared-memory contract between the skillspring reproducer and a joint-control process
 * (iceoryx2), as in proto/src/shm.rs. Checked against the Rust layout by proto/tests/shm_layout.rs.
 * Services per robot id: "skillspring/<robot>/state" (RobotState, published by the joint side
 * every period), "skillspring/<robot>/state-ready" (event), "skillspring/<robot>/command"
 * (Command, published by the reproducer). iceoryx2 type names: "skillspring::RobotState",
 * "skillspring::Command". Times are CLOCK_MONOTONIC nanoseconds. */
#ifndef SKILLSPRING_SHM_H
#define SKILLSPRING_SHM_H

#include <stdint.h>

#define SKILLSPRING_MAX_EFFECTORS 2
/* skillspring_robot_state.flags: */
/* the joint side is holding (decelerating to rest): no fresh command within its watchdog, or
 * the fresh command has SKILLSPRING_COMMAND_HOLD */
#define SKILLSPRING_STATE_HOLDING 1u
/* the command of the period before this state broke one of the joint side's limits (maximum
 * acceleration or velocity, the workspace box) and was clamped to them; cleared by the first
 * period the command is applied unclamped */
#define SKILLSPRING_STATE_LIMITED 2u
/* skillspring_command.flags: */
/* a skill is running and the command should be applied (else the joint side holds) */
#define SKILLSPRING_COMMAND_ACTIVE 1u
/* at least one candidate frame is older than the reproducer's configured age */
#define SKILLSPRING_COMMAND_STALE_FRAME 2u
/* hold (decelerate to rest, SKILLSPRING_STATE_HOLDING) whatever the other bits and the
 * accelerations say, exactly as the watchdog does; the reproducer sends it when it cannot
 * compute a command (a failed tick) */
#define SKILLSPRING_COMMAND_HOLD 4u

typedef struct {
    double position[3];    /* m, world frame */
    double orientation[4]; /* quaternion x, y, z, w */
    double velocity[3];    /* m/s */
} skillspring_effector_state;

typedef struct {
    uint64_t seq;
    uint64_t timestamp_ns;
    uint32_t effector_count;
    uint32_t flags; /* SKILLSPRING_STATE_* */
    skillspring_effector_state effectors[SKILLSPRING_MAX_EFFECTORS];
} skillspring_robot_state;

typedef struct {
    double acceleration[3]; /* K^P (y - x) - K^V dx */
    double attractor[3];
    double stiffness[9]; /* row-major 3 x 3 */
    double damping[9];
} skillspring_effector_command;

typedef struct {
    uint64_t seq;
    uint64_t state_seq; /* the RobotState.seq answered */
    uint64_t state_timestamp_ns;
    uint64_t sent_ns;
    uint32_t effector_count; /* 1..the state's count: the effectors beyond it are held */
    uint32_t flags; /* SKILLSPRING_COMMAND_* */
    skillspring_effector_command effectors[SKILLSPRING_MAX_EFFECTORS];
} skillspring_command;

_Static_assert(sizeof(skillspring_effector_state) == 80, "effector state layout");
_Static_assert(sizeof(skillspring_robot_state) == 184, "robot state layout");
_Static_assert(sizeof(skillspring_effector_command) == 192, "effector command layout");
_Static_assert(sizeof(skillspring_command) == 424, "command layout");

#endif
