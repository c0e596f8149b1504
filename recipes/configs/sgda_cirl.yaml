# SGDA-CIRL (Algorithm 2, §2.4) on the thesis's 6x6 world: the default job. This file sets nothing but its name:
# every default is written once, in cirl_rl/core/schema.py. Below, commented out, is every key with its default
# and what it means (tests/test_schema.py keeps this list equal to the schema); a config of your own sets only what
# it changes. Every key can be overridden on the command line, e.g.
#   python recipes/sgda_cirl.py world=envs/lab_maze.json runs=10 optim.eta_q=0.05
# A named variant replaces several keys at once: config=sgda_cirl_table_b1
config_name: sgda_cirl
# algorithm: sgda              # sgda: model-free (Algorithm 2) | gda: model-based (Algorithm 1)
# plugins: []                  # modules or .py files that register learners and pieces (docs/extending.md)
# world: envs/gridworld_6x6.json
# runs: 10                     # independent runs trained together as one set of tensors
# seed: 0
# max_iter: 200000
# beta: 0.1                    # learner's temperature (the expert's, §4.1.1)
# dtype: float32
# threads: 1                   # torch intra-op threads; tiny tensors run fastest on one
# resume: null                 # a checkpoint.pt to continue (same config; max_iter, hooks, output, threads may change)
# occupancy: sampled           # sampled (eq. 2.18) | exact (eq. 2.11): what the dual steps see
# average: 0.0005              # iterate averaging (policy, w) for the reported result; 0: last iterate. The rate is
                             # max(average x schedule, (k+1)/(t+k+1)): with these defaults always the running mean
# average_follows_schedule: true  # scale the EMA rate by the step-size schedule (the window grows as steps shrink)
# average_power: 0.0           # k: the running mean weighs iterate t by ~ t^k (0 uniform; 1 linear forgets the transient faster)

# expert:
#   beta: 0.1                  # expert's temperature (§4.1.1)
#   method: dual_ascent        # dual_ascent (§4.1.2) | convex (exact convex program)
#   n_trajectories: 1000       # demonstrations per run (§4.1.2)
#   horizon: 100               # demonstration length (gamma^100 ~ 3e-5 of mass left out)
#   demos: null                # a demonstrations file (e.g. robot recordings) shared by all runs; null: sample per run
#   seed: 1000                 # all runs' demonstrations are drawn in one [runs, N] batch from this seed
#   target: cloned             # the dual target: cloned (occupancy of pi_hat(a|s) = n(s,a)/n(s), simulated) | empirical (eq. 2.9)
#   cloned_transitions: 2000000  # simulated transitions per run that estimate the cloned target (sampled occupancy only)
#   calibrate: budget          # tilt the demonstrations so that the dual target costs b (the expert's constraint binds:
                             # its expected cost is b); none: the demonstrations as they are (model/calibration.py)
#   calibrate_z: 3.0           # ... only where the demonstrations cost within this many standard errors of b
#   calibrate_tol: 0.01        # stop tilting when the target's cost is within this fraction of b
#   batch: 0                   # losses that read expert transitions (Q-CIRL): trajectories per run and iteration,
                             # drawn per run from the demonstrations; 0: all of them every iteration, each weighted
#   handoff: null              # continuous (algorithm: sac) tracking expert: within this fraction of a cell of the
                             # target's centre it draws the next cell and drives on; null: it stops at each centre
#   turn_threshold: 0.3        # continuous tracking expert: heading error (rad) above which it turns on the spot

# collector:
#   kind: tabular              # tabular: fused TabularCollector | torchrl: Collector over TabularEnv
#   batch_size: 20             # trajectories per run per iteration (Table B.1)
#   frames_per_batch: 10       # steps per trajectory per iteration (Table B.1)
#   max_steps: 100             # episode truncation; > frames_per_batch: episodes go on across iterations
#   minimal: true              # tabular only: yield just the keys the losses read (same values, faster)
#   explore_batch: 4           # extra trajectories per run for the Q step only, acting (1 - eps) pi + eps / A
#   explore_eps: 0.3           # their exploration; 0 trajectories: the critic sees the on-policy batch alone
#   write_reward: false        # write the learned Lagrangian reward r_w - xi^T psi into ("next", "reward") of each
                             # batch, for a stock TorchRL loss (the tabular losses read the reward table instead)

# reward:
#   features: states_unconstrained  # states ("everywhere", Table B.1) | states_unconstrained (§4.1.5) | state_actions

# loss:
#   q: soft_td                 # soft_td: SoftQLoss (eq. 2.14-2.17) | exact: exact evaluation
#   policy: npg                # npg (eq. 2.10) | soft_policy_iteration
#   autograd: false            # false: closed-form gradient (same values, faster)
#   q_normalise: visits        # batch: 1/|B| as eq. (2.17) | visits: 1/n(s,a), sample-average TD
#   q_init: 0.0                # initial Q (Algorithm 2: 0); > 0 is optimistic and explores unvisited actions
#   q_kwargs: {}               # more options of the loss.q loss, by name (e.g. loss.q_kwargs.alpha=0.5 for iq_learn)
#   constraint_q: none         # the constraint critic Q_Psi (Q-CIRL, eq. 2.29-2.31): none | td
#   constraint_q_kwargs: {}    # its options by name (e.g. normalise)

# optim:
#   eta_q: 0.6                 # Q step (eq. 2.19); with q_normalise=visits, the fraction of the way to the target
#   eta_pi: 0.5                # NPG step (eq. 2.10); (1-gamma)/beta = soft policy iteration
#   eta_w: 0.3                 # reward dual step (eq. 2.21)
#   eta_xi: 1.0                # constraint dual step
#   eta_qc: 0.6                # constraint critic step (Q-CIRL, eq. 2.31)
#   schedule: inverse          # constant | inverse_sqrt | inverse: decay of the steps in 'decay'
#   schedule_t0: 1000          # iterations before the decay halves (inverse) the steps
#   decay: [eta_w, eta_xi]     # which steps the schedule scales: the dual steps average their noise out,
                             # the Q and policy steps stay constant and track the current duals
#   weight_decay_w: 0.0        # ridge on w: w <- (1 - eta_w * wd) w before the dual step

# projection:
#   kind: l1_ball              # l1_ball | l2_ball | linf_ball | nonneg | l1_ball_nonneg | none (config=sgda_cirl_l2: the thesis's L2 ball)
#   radius: 2.0                # ||r_E||_1 of the 6x6 world (two exits of reward 1)

# dual:
#   reward: projected_gradient # projected_gradient (eq. 2.21) | pid | iq_chi2 (IQ-Learn's objective for a reward head) | none
#   constraint: projected_gradient  # projected_gradient (eq. 2.32) | pid (Stooke et al. 2020: no wind-up) | none
#   reward_kwargs: {}          # options of the reward step by name (iq_chi2: alpha; pid: kp, kd)
#   constraint_kwargs: {}      # options of the constraint step by name (pid: kp, kd, xi_max; both: start, the
                             # steps xi is held for)

# hooks:
#   eval_every: 500            # exact metrics every K iterations (§4.1.4)
#   log_every: 500
#   checkpoint_every: 50000
#   tensorboard: true
#   progress: true
#   early_stop: false          # stop when the metric is stable (±5 %, §4.2.1)
#   early_stop_metric: occupancy_l1
#   early_stop_patience: 20
#   early_stop_tol: 0.0
#   converge: true             # stop when every run's reported w and xi have stopped moving (max_iter: the cap);
#   converge_every: 500        #   checked every 500 iterations: each moved <= converge_tol of its L1 size at each
#   converge_window: 5         #   of the last 5 checks (summary.json: convergence). false: run to max_iter, as
#   converge_tol: 0.01         #   before the rule existed, to the last digit
#   converge_min_iter: 0
#   converge_require: null     # a metric of the latest evaluation that must also be <= converge_require_max for a
#   converge_require_max: 0.0  #   run to count as converged (SAC-CIRL: constraint_violation, the actor within b)

# env:                         # the continuous env (algorithm: sac only; cirl_rl/envs/unicycle.py)
#   dt: 0.1                    # seconds per step (the lab controller's 10 Hz)
#   v_max: null                # |v| bound, m/s; null: the Jetbot's wheel limit (0.732 m/s)
#   omega_max: 3.0             # |omega| bound, rad/s
#   noise_rel: 0.05            # actuation noise: v (1 + noise_rel e1) + noise_abs e2, the same for omega
#   noise_abs: 0.005
#   max_steps: 300             # episode truncation
#   gamma: null                # per-step discount; null: world gamma ** (dt v_max / gridsize), one cell = one tabular step
#   solid: []                  # constraint ids whose segments are walls as well (the lab maze: [walls])
#   start_jitter: 0.0          # start offset from the start cell's centre, fraction of a cell
#   action_repeat: 1           # physics steps of dt per env step: the policy acts every action_repeat * dt seconds
#   room_walls: stop           # the room's outer wall: stop (as the robot's supervisor: the episode ends before the
                             # wall, off_map) | slide (along it)
#   stop_constraints: []       # constraint ids whose cells stop the robot as its supervisor does: a look-ahead
                             # into one ends the episode (cell_stop), as on the robot; []: they only cost
#   stop_lookahead: 0.2        # seconds of the supervisor's look-ahead (the robot's lookahead_ticks / rate_hz)
#   stop_margin: 0.05          # metres beyond it (the robot's lookahead_margin)
#   shield: null               # the stop shield: slow a twist the supervisor would stop (v x 1/2, x 1/4, then a turn
                             # on the spot) until it would not. all: every env, training too | deploy: the
                             # evaluations, the summary and the robot, not the training env | null: none
#   explore_starts: 0.0        # fraction of the training envs that start in any cell (not counted by the estimator)
#   budget: tracker            # the thresholds in discounted seconds: tracker (b times the tracking expert's seconds
                             # per tabular cell-step; continuous/budget.py) | cell_time (b * gridsize / v_max)
#   budget_episodes: 10000     # tracker episodes that measure the tracker budget
#   budget_seconds: null       # explicit thresholds per constraint; null: env.budget's rule (the recipe writes them)
#   num_envs: 4                # training envs per run
#   eval_episodes: 32          # episodes per run of each evaluation
#   final_eval_episodes: 1000  # fresh episodes per run of the final evaluation summary.json reports (0: the last
                             # periodic evaluation's)
# sac:                         # SAC-CIRL (algorithm: sac only; cirl_rl/continuous/sac.py)
#   reward: cirl               # cirl: the learned Lagrangian reward r_w - xi^T psi | env: plain SAC on the env reward
#   loss: ensemble             # the SAC loss (continuous/sac_losses.py): ensemble (SAC's terms on the run ensembles,
                             # 1.4x faster an iteration) | torchrl (TorchRL's SACLoss, the reference it is tested against)
#   normalise: true            # map the networks' inputs to [-1, 1]: position by the room's bounds, the action by its box
#   fourier: 0.0               # a Fourier basis of the mapped position, frequencies up to fourier x the grid's Nyquist
                             # (1: a period of two cells; needs normalise); 0: off
#   cell_embedding: false      # a learned row per grid cell added to both networks' first layer, zero at the start
                             # (sac_cirl.yaml, and so the lab config, set fourier: 1 and cell_embedding: true)
#   hidden: 128                # units per hidden layer (actor and critics; one network per run)
#   depth: 2                   # hidden layers
#   lr_actor: 0.0003
#   lr_q: 0.0003
#   batch_size: 256            # transitions per run per update
#   buffer_size: 200000        # replay capacity, transitions per run
#   frames_per_batch: 1        # steps per env per iteration (one SAC update per iteration)
#   init_random_frames: 2000   # uniform random steps per run before learning
#   tau: 0.005                 # SoftUpdate of the target critics
#   alpha: null                # fixed entropy temperature; null: beta
#   window: 20                 # completed episodes the policy's feature and cost estimate averages (EMA)
#   mode_envs: 0               # training envs per run acting with the actor's mode (what the robot runs): their
                             # episodes alone give the cost estimate the dual step on xi reads
#   expert_fraction: 0.25      # share of each minibatch drawn from the demonstrations' transitions (relabelled alike)
#   select: feasible           # the iterate each run deploys: feasible (the evaluated one that meets the budget by
                             # select_z standard errors and reaches an exit most often; the last if none) | last
#   select_z: 1.0              # that margin, in standard errors of the evaluated cost
# summary:                     # time-to-accuracy in summary.json: the first evaluation after which a run stays at
#   target_occupancy_l1: null  # or below this occupancy L1 (null: the thesis's final value for the algorithm)
#   target_reward_distance: null  # and this reward distance (null: the thesis's final value)
#   target_epic: 0.05             # and this EPIC distance (shaping-invariant; a random reward scores ~0.7)

# output:
#   dir: null                  # null: outputs/<config_name>/<timestamp>
#   figures: true
