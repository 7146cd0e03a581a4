"""The paper's model as mathematics: the 12-state rigid-body equations (eq. 1/2), the mixer
of eq. (4) and its inverse, the packed parameter layout (``PaperParams``) and the state,
input and disturbance slots.

Both sides of a control loop use these equations: the vehicle integrates them as its plant
(vehicle/), the controllers invert them and their observers subtract them (control/). They
live here so that neither depends on the other (control never imports vehicle; parameters
are passed in). Pure functions and constants: no sockets, no clocks, no state.
"""
