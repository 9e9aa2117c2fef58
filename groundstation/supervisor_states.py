"""The session states of supervisor_state_t.state and the flight-computer requests (GS_CONTROL REQUEST)."""

from netcatch import contracts

IDLE, ARMING, RUNNING, EPISODE_END, HOLD, LAND, KILLED, DONE = range(8)
NAMES = ("idle", "arming", "running", "episode_end", "hold", "land", "killed", "done")

REQUEST_NONE, REQUEST_ARM, REQUEST_DISARM, REQUEST_KILL = range(4)

# nc_fc_mode (netcatch/contracts.py, which the firmware's header is generated from)
FC_MODE_NAMES = contracts.FC_MODES
FC_DISARMED, FC_ACTIVE, FC_FAILSAFE_LAND, FC_MOTORS_OFF, FC_KILLED = (FC_MODE_NAMES.index(name) for name in (
    "disarmed", "active", "failsafe_land", "motors_off", "killed"))
