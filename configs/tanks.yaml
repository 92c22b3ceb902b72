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
#              Observer: lambda_o is inside the storage (q_tilde_dot_bar = q_dot - lambda_o q_hat_dot), so the
#              controller compensates its rate, which the lag bounds by 1/tau_s; below L it is capped by H/L (reserve).
#   rise_s [s] torque tank: the applied lambda_f rises at most dt/rise_s per sample and drops at once (0 = the
#              paper's lambda_f*). lambda_f <= lambda_f*, so the tank never pays more than the paper's law. Without it
#              lambda_f jumps 0 -> 1 in one sample where P_f changes sign in the band: theta_d jumps by F_f/K.
#   order  observer tank: order of the lambda_o lag (1; 2 = critically damped, omega = 2/tau_s: lambda_o_dot is
#              continuous, so the compensating feed-forward has no steps). docs/passivity.md item 3.
#   P_max_w [W] design bound of the observer-port power |P_o|. Start-up check (conditions.require_tanks):
#              observer tau_s > control dt and L > P_max_w tau_s (the reserve pays for the lambda_o decay, so
#              lambda_o never has to fall faster than it can be compensated). docs/passivity.md derives both.
torque:
  U: 1.0
  L: 0.005
  delta: 0.05
  H0: 0.5
  eps_w: 0.05
  tau_s: 0.0     # lambda_f is not in the storage: the paper's lambda_f* (a lag here lets the tank overdraw)
  rise_s: 0.01   # rises of lambda_f over >= 10 ms (drops at once)
observer:
  U: 3.0
  L: 1.5         # reserve: > P_max_w tau_s = 1.0 J (margin 0.5 J)
  delta: 0.05
  H0: 2.0
  eps_w: 0.05
  order: 2
  tau_s: 0.05    # |d lambda_o/dt| <= 1/tau_s: the compensating feed-forward M lambda_o_dot q_hat_dot stays bounded
  P_max_w: 20.0  # the exo with a fighting wearer and 30 ms assistance latency: |P_o| up to ~20-40 W (docs/sweep.md)
