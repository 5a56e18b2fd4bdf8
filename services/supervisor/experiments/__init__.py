"""The paper's experiments, one module each, run by softhand_services.supervisor.main.

Every module has `run(sup, results, cfg)` (framework.Supervisor, framework.Results, its
typed config from softhand.experiment_config, where the experiment is registered by name)
and may set `NEEDS` (services to check; default the hand's) and `HAND` (False, or a
function of the config, for runs without a hand). A module with `main(cfg)`
(experiments/all.py) owns its own lifetime.

    calibration           section IV-A / Fig. 5   internal-force model per finger
    estimation_accuracy   Figs. 6-7               estimate vs scale at several bends
    step_response         Fig. 8                  force steps 0 -> 3 -> 2 N
    contact_switch        Fig. 9                  approach, then force control at contact
    safe_grasp, hardness, all                     (Table I, Fig. 11, everything)
"""
