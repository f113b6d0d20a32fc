-- champion_history: every move of the champion and challenger aliases, oldest first — which
-- version took the alias from which, why, the gate's safety metrics of both in that evaluation, and
-- the share of the candidate's decisions the safety law cut (the gate refuses more than 10 %).
SELECT p.seq, p.utc, p.alias, p.version, p.previous, p.reason,
       mv.algorithm, mv.dataset_id, mv.optuna_study, mv.optuna_trial,
       (p.candidate->>'near_miss_2s')::DOUBLE AS candidate_near_miss_2s,
       (p.incumbent->>'near_miss_2s')::DOUBLE AS incumbent_near_miss_2s,
       (p.candidate->>'near_miss_05s')::DOUBLE AS candidate_near_miss_05s,
       (p.incumbent->>'near_miss_05s')::DOUBLE AS incumbent_near_miss_05s,
       (p.candidate->>'collisions')::DOUBLE AS candidate_collisions,
       (p.incumbent->>'collisions')::DOUBLE AS incumbent_collisions,
       (p.candidate->>'ttc_mean')::DOUBLE AS candidate_ttc_mean,
       (p.incumbent->>'ttc_mean')::DOUBLE AS incumbent_ttc_mean,
       (p.candidate->>'jerk_mean')::DOUBLE AS candidate_jerk_mean,
       (p.incumbent->>'jerk_mean')::DOUBLE AS incumbent_jerk_mean,
       (p.candidate->>'shield_share')::DOUBLE AS candidate_shield_share,
       (p.incumbent->>'shield_share')::DOUBLE AS incumbent_shield_share,
       a.version IS NOT NULL AS holds_alias_now
FROM promotions p
LEFT JOIN model_versions mv ON mv.version = p.version
LEFT JOIN aliases a ON a.alias = p.alias AND a.version = p.version
ORDER BY p.seq;
