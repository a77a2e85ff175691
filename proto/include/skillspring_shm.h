/* The shared-memory contract between the skillspring reproducer and a joint-control process
 * (iceoryx2 0.10), as in proto/src/shm.rs. Checked against the Rust layout by
 * proto/tests/shm_layout.rs. Times are CLOCK_MONOTONIC nanoseconds.
 *
 * Services per robot id (iceoryx2 default service settings; open them if they exist, else
 * create them, since either side may start first):
 *   "skillspring/<robot>/state"        publish-subscribe of skillspring_robot_state (type name
 *                                      SKILLSPRING_STATE_TYPE_NAME), published by the joint side
 *                                      once per period;
 *   "skillspring/<robot>/state-ready"  event, notified by the joint side after each state;
 *   "skillspring/<robot>/command"      effector 0's command board: a blackboard with key type
 *                                      uint64_t (Rust u64) and SKILLSPRING_COMMAND_SLOTS
 *                                      entries, keys 0..15, each a skillspring_command (type
 *                                      name SKILLSPRING_COMMAND_TYPE_NAME) initialised to
 *                                      zeroes but layout (all zero is fine too: sent_ns 0);
 *                                      written by the reproducer of effector 0;
 *   "skillspring/<robot>/command/1"    effector 1's command board, the same, written by the
 *                                      reproducer of effector 1 (a second arm is a second
 *                                      reproducer, --effector 1: a blackboard has one writer).
 *
 * What a joint-control process (the blackboards' reader) must do with each effector's command
 * board (a one-armed controller needs effector 0's only):
 *   1. Open it, or create it with the 16 zeroed entries if it does not exist; attach one
 *      reader and take an entry handle for every key 0..SKILLSPRING_COMMAND_SLOTS-1, once,
 *      outside the control loop.
 *   2. Every period read all 16 entries and take the one with the greatest sent_ns as the
 *      newest command. sent_ns == 0 is an unwritten (or released) entry, never a command.
 *      A command on effector n's board drives effector n only, with its effectors[n] entry;
 *      its other entries are not read.
 *      The reproducer writes slot 0; a slot above 0 is written only when a dead writer's claim
 *      on the lower ones could not be released, and entries of dead writers keep their last
 *      command (older sent_ns), so the greatest sent_ns is always the live writer's.
 *   3. Take a command once per change of (seq, sent_ns), and only if it has layout
 *      SKILLSPRING_SHM_LAYOUT and answers a state of this run (state_timestamp_ns not before
 *      the first state published, state_seq not a state not published yet) with
 *      effector_count above n and at most the state's, and a finite acceleration for effector
 *      n (and a finite angular_acceleration with SKILLSPRING_COMMAND_ORIENTATION; a
 *      non-finite one also drops the command taken before: effector n holds at once); a command is fresh while state_seq is one of the
 *      last few states published (the watchdog, 3 periods in skillspring-joint-sim): without
 *      a fresh command hold effector n (decelerate to rest) and set SKILLSPRING_STATE_HOLDING
 *      and SKILLSPRING_STATE_HELD(n). Each effector has its own watchdog: one arm's
 *      reproducer stopping holds that arm only.
 *   4. After a writer dies (SIGKILL, crash): nothing beyond 3. The watchdog holds; the
 *      restarted reproducer removes the dead node's resources, takes the single writer port
 *      and releases the entry claims the dead writer left (which iceoryx2 0.10 itself never
 *      does), and writes slot 0 again: the same board, the same entries, so the reader needs
 *      no re-attach and no repair logic. Removing dead nodes now and then (iceoryx2's node
 *      cleanup) is good practice but not required for this.
 *   Only if the claims cannot be released (all 16 entries claimed by dead writers, e.g. left
 *   by older reproducer builds) does the reproducer refuse to start, with an error saying so:
 *   stop it and restart the joint-control process, so that the board is created anew once no
 *   process has the old one open. (skillspring-joint-sim also releases such claims itself, and
 *   as a last resort replaces the board and re-attaches its reader; a C controller need not.)
 * The orientation: a command with SKILLSPRING_COMMAND_ORIENTATION drives effector n's
 * orientation too, by its angular_acceleration (within the joint side's angular limits; a
 * hold brakes the angular velocity to rest like the linear one); without it the joint side
 * keeps the hand's orientation its own way. Every state carries each hand's orientation and
 * angular_velocity (world frame).
 * Never write to the command board from the joint side: it has a single writer port, the
 * reproducer's. */
#ifndef SKILLSPRING_SHM_H
#define SKILLSPRING_SHM_H

#include <stdint.h>

/* The layout of the types below, in their `layout` field and their iceoryx2 type names.
 * Layout 1 (before orientation) had no field and the plain names "skillspring::RobotState" and
 * "skillspring::Command" (184 and 424 bytes). iceoryx2 refuses to connect ports of different
 * types, so a process of another layout fails at attach; skillspring's own processes then
 * name both layouts (proto::shm::state_service). */
#define SKILLSPRING_SHM_LAYOUT 2u
#define SKILLSPRING_STATE_TYPE_NAME "skillspring::RobotState/2"
#define SKILLSPRING_COMMAND_TYPE_NAME "skillspring::Command/2"
#define SKILLSPRING_MAX_EFFECTORS 2
/* entries (keys 0..SKILLSPRING_COMMAND_SLOTS-1) of the command blackboard; the first key: */
#define SKILLSPRING_COMMAND_SLOTS 16u
#define SKILLSPRING_COMMAND_KEY 0u
/* skillspring_robot_state.flags: */
/* the joint side is holding an effector (decelerating it to rest): no fresh command on its
 * board within the watchdog, or the fresh command has SKILLSPRING_COMMAND_HOLD */
#define SKILLSPRING_STATE_HOLDING 1u
/* which effectors are held: bit 8 + n for effector n (set with SKILLSPRING_STATE_HOLDING) */
#define SKILLSPRING_STATE_HELD(n) (1u << (8u + (n)))
/* the command of the period before this state broke one of the joint side's limits (maximum
 * acceleration or velocity, the workspace box; on an arm also a joint's torque, torque rate,
 * position or velocity limit) and was clamped to them; cleared by the first period the command
 * is applied unclamped */
#define SKILLSPRING_STATE_LIMITED 2u
/* skillspring_command.flags: */
/* a skill is running and the command should be applied (else the joint side holds) */
#define SKILLSPRING_COMMAND_ACTIVE 1u
/* at least one candidate frame is older than the reproducer's configured age */
#define SKILLSPRING_COMMAND_STALE_FRAME 2u
/* hold (decelerate to rest, SKILLSPRING_STATE_HOLDING) whatever the other bits and the
 * accelerations say, exactly as the watchdog does; the reproducer sends it in every lifecycle
 * state but Running and Done (no model, not started, waiting for or holding on stale frames,
 * stopped by an operator; proto/src/lifecycle.rs) and when it cannot compute a command (a
 * failed tick); its acceleration is then zero, the attractor and gains are informative */
#define SKILLSPRING_COMMAND_HOLD 4u
/* effectors[n] carries an orientation command: its orientation attractor, rotational stiffness
 * and damping are set and its angular_acceleration is to be applied. Without it the command
 * says nothing about the orientation (those fields are not read): the joint side keeps the
 * hand's orientation its own way (skillspring-joint-sim's --wrist script; an arm holds it) */
#define SKILLSPRING_COMMAND_ORIENTATION 8u

typedef struct {
    double position[3];         /* m, world frame */
    double orientation[4];      /* quaternion x, y, z, w, world frame */
    double velocity[3];         /* m/s */
    double angular_velocity[3]; /* rad/s, world frame */
} skillspring_effector_state;

typedef struct {
    uint32_t layout; /* SKILLSPRING_SHM_LAYOUT */
    uint32_t effector_count;
    uint32_t flags;    /* SKILLSPRING_STATE_* */
    uint32_t reserved; /* zero */
    uint64_t seq;
    uint64_t timestamp_ns;
    skillspring_effector_state effectors[SKILLSPRING_MAX_EFFECTORS];
} skillspring_robot_state;

typedef struct {
    double acceleration[3]; /* K^P (y - x) - K^V dx */
    double attractor[3];
    double stiffness[9]; /* row-major 3 x 3 */
    double damping[9];
    /* The orientation spring, read only with SKILLSPRING_COMMAND_ORIENTATION (world frame):
     * K_o^P 2 Log(q_hat q^-1) - K_o^V w, an acceleration (rad/s^2) as the position's is, with
     * Log(q) = the vector part of q times acos(w)/|vector part| after flipping q to w >= 0
     * (|Log q| is half the rotation angle). */
    double angular_acceleration[3];
    double orientation_attractor[4]; /* q_hat, quaternion x, y, z, w */
    double orientation_stiffness[9]; /* K_o^P, row-major 3 x 3 */
    double orientation_damping[9];   /* K_o^V */
} skillspring_effector_command;

typedef struct {
    uint32_t layout;         /* SKILLSPRING_SHM_LAYOUT */
    uint32_t effector_count; /* the state's count; effector n's board needs it above n */
    uint32_t flags;          /* SKILLSPRING_COMMAND_* */
    uint32_t reserved;       /* zero */
    uint64_t seq;
    uint64_t state_seq; /* the RobotState.seq answered */
    uint64_t state_timestamp_ns;
    uint64_t sent_ns;
    skillspring_effector_command effectors[SKILLSPRING_MAX_EFFECTORS];
} skillspring_command;

_Static_assert(sizeof(skillspring_effector_state) == 104, "effector state layout");
_Static_assert(sizeof(skillspring_robot_state) == 240, "robot state layout");
_Static_assert(sizeof(skillspring_effector_command) == 392, "effector command layout");
_Static_assert(sizeof(skillspring_command) == 832, "command layout");

#endif
