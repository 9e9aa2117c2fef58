"""The values that Python and C must agree on and that are not parameters: the task's done reasons, the policy's
observation and command sizes, the flight computer's modes. JAX-free, so the ground station reads them without
loading JAX; `netcatch params --header` writes them into build/include/netcatch_params.h (render_c), which the C
task (sim_c/nc_task.h) and the firmware (firmware/core/nc_fc.h) take them from. The exported policy kernel keeps
its own NC_OBS_SIZE and NC_CMD_SIZE (an export folder compiles alone); the firmware checks them against these when
it is built (firmware/core/nc_fc.c).
"""

from __future__ import annotations

# The index of each is the task's done code (training/task.py TaskState.reason, sim_c's nc_task_step).
DONE_REASONS = ("running", "catch", "pursuer_crash", "evader_crash", "double_crash", "timeout")
OBS_SIZE = 24  # a policy's observation (training/task.py observe)
CMD_SIZE = 4  # its command: collective thrust and three body rates
# nc_fc_mode: the index of each is its value (the firmware's status frames carry it).
FC_MODES = ("disarmed", "active", "failsafe_land", "motors_off", "killed")


def render_c() -> list[str]:
    """These values as C: macros for the sizes, enums for the done reasons and the flight computer's modes."""
    done = ", ".join(f"NC_{name.upper()} = {i}" for i, name in enumerate(DONE_REASONS))
    modes = ",\n".join(f"    NC_FC_{name.upper()} = {i}" for i, name in enumerate(FC_MODES))
    return ["/* Contracts (netcatch/contracts.py): shared with Python, not parameters. */",
            f"#define NC_CONTRACT_OBS_SIZE {OBS_SIZE}",
            f"#define NC_CONTRACT_CMD_SIZE {CMD_SIZE}",
            "/* Done reasons (contracts.DONE_REASONS). */",
            f"enum {{ {done} }};",
            "/* The flight computer's modes (contracts.FC_MODES). */",
            f"typedef enum {{\n{modes}\n}} nc_fc_mode;"]
