# Energy tanks of the passivity-based correction (paper: torque tank H_f = t_f^2/2, observer tank H_o = t_o^2/2,
# equ:F_cor, equ:q_cor, table tab:passiv). One set per tank; atp_warp.control.passivity.gains.load_tanks reads it.
#   U      [J] upper storage limit: above it the tank stops storing (beta = 0)
#   L      [J] lower limit: below it the tank is empty (alpha = 0: the corrected term is switched off)
#   delta  [J] width of the cosine transition alpha = (1 - cos(pi (H - L)/delta))/2 on [L, L + delta]
#   H0     [J] initial energy
#   eps_w  [W] one-sided smoothing of the binary gamma over the port power (0 = the paper's hard switch);
#              gamma only leaves its passive value on the passive side, so table tab:passiv still holds.
#   tau_s  [s] lag of the applied scale lambda behind the paper's lambda* = gamma + alpha (1 - gamma); the tank
#              is charged for the applied scale (R <= 0 for any lambda). <= the control period: lambda = lambda*.
#              The observer lag acts upward only: applied = min(lagged, lambda*), so a paying tank never goes below L.
torque:
  U: 1.0
  L: 0.005
  delta: 0.05
  H0: 0.5
  eps_w: 0.05
  tau_s: 0.0     # F_bar_f needs no derivative (the theta_d prefilter smooths it); a lag here lets the tank overdraw
observer:
  U: 1.0
  L: 0.005
  delta: 0.05
  H0: 0.5
  eps_w: 0.05
  tau_s: 0.05    # d/dt of q_hat_dot_bar enters theta_d: the lag keeps it bounded (no chatter of lambda_o)
