(** * Constants the proofs assume — the same numbers as [proofs/constants.toml].

    [tests/test_proof_binding.py] parses every [Definition NAME : TYPE := VALUE.] line below and
    checks it against the [monitor] table of constants.toml, which the code reads
    ([qpsafe.monitor.CONSTANTS]).  Powers of two are written as exponents ([..._log2]).
    Edit a number here only together with constants.toml and the theorems that use it. *)

From Coq Require Import ZArith Reals.
From Flocq Require Import Core.
Open Scope R_scope.

(** The monitor's rounding allowance: eps = 2^eps_log2. *)
Definition eps_log2 : Z := -40.
(** The number of terms of a row, n (the joint count). *)
Definition max_terms : nat := 7.
(** |g_i| <= g_abs_max, g = v^T J (metres per radian). *)
Definition g_abs_max : R := 2.
(** |qdot_i| <= qdot_abs_max (rad/s). *)
Definition qdot_abs_max : R := 4.
(** dt in [2^dt_min_log2, 2^dt_max_log2] (s). *)
Definition dt_min_log2 : Z := -12.
Definition dt_max_log2 : Z := -3.
(** |d| <= d_abs_max (m). *)
Definition d_abs_max : R := 4.
(** m in [m_min, m_max] (m). *)
Definition m_min : R := 0.
Definition m_max : R := 1.
(** gamma in [gamma_min, gamma_max]. *)
Definition gamma_min : R := 0.
Definition gamma_max : R := 1.

Definition eps : R := bpow radix2 eps_log2.
Definition dt_min : R := bpow radix2 dt_min_log2.
Definition dt_max : R := bpow radix2 dt_max_log2.

(** The smallest allowance the monitor theorem proves sound: 2^-45 (eps must lie in [2^-45, 1]). *)
Definition eps_proven_log2 : Z := -45.
