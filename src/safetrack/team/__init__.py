"""Team mode (reference 7): every robot its own node with its own belief, talking only to the
robots its radio reaches. :mod:`~safetrack.team.node` is the sans-IO robot node,
:mod:`~safetrack.team.messages` every message, :mod:`~safetrack.team.radio` the emulated
radio, :mod:`~safetrack.team.transport` the memory transport (and
:mod:`~safetrack.team.zenoh_transport` the Zenoh one), :mod:`~safetrack.team.launch` the
world side that runs a team."""
