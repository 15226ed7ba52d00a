(** * The argument end to end: the monitor's binary64 check keeps the true distance >= 0.

    [monitored_invariant]: if at every tick the monitor (qpsafe.monitor.row_holds, in binary64)
    accepts the row of the command, on inputs in the proven ranges, and the error budget of
    Errors.v holds, the true distance to the element stays >= 0 at every tick.

    [fallback_exact_rows]: in a safe state, the fallback's command satisfies every exact row. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From QPSafe Require Import Constants Monitor Invariance Errors Fallback.
Open Scope R_scope.

Section Monitored.

Variable choice : Z -> bool.
Variables (dt m gamma : R).
(** Tick k: the row's coefficients g k, the command qd k, the perceived distance dhat k. *)
Variables (g qd : nat -> list R) (dhat : nat -> R).
Variables (D Dpred a_true : nat -> R) (E_lin E_grad E_track Z : R).

Hypothesis inputs_in_range : forall k, in_range (g k) (qd k) dt (dhat k) m gamma.
Hypothesis monitor_accepts : forall k, row_accepts choice (g k) (qd k) dt (dhat k) m gamma eps.
Hypothesis linearisation :
  forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error :
  forall k, Rabs (a_true k - dot_ex 0 (combine (g k) (qd k)) * dt) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * m.

Theorem monitored_invariant : 0 <= D O -> forall k, 0 <= D k.
Proof.
  assert (Hg : 0 <= gamma <= 1).
  { destruct (inputs_in_range O) as (_ & _ & _ & _ & _ & _ & _ & H).
    unfold gamma_min, gamma_max in H. exact H. }
  apply (budget_invariant gamma m D Dpred dhat (fun k => dot_ex 0 (combine (g k) (qd k)) * dt)
           a_true E_lin E_grad E_track Z Hg linearisation gradient_error tracking percept).
  - intros k. apply (monitor_row_sound_constants choice); auto.
  - exact budget.
Qed.

End Monitored.

Section FallbackExact.

Variable choice : Z -> bool.

(** In a safe state (every row accepts qdot = 0) the fallback's command, if in range
    (the code checks it with in_range), satisfies every exact row. *)
Theorem fallback_exact_rows (rows : list FRow) (x : list R) (dt gamma : R) (cands : list R) :
  (forall r, In r rows -> zero_ok choice gamma eps r) ->
  (forall r, In r rows ->
     in_range (fg r) (fallback choice rows x dt gamma eps cands) dt (fd r) (fm r) gamma) ->
  forall r, In r rows ->
    row_exact (fg r) (fallback choice rows x dt gamma eps cands) dt (fd r) (fm r) gamma.
Proof.
  intros Hsafe Hrange r Hr.
  apply (monitor_row_sound_constants choice); [apply Hrange; exact Hr|].
  apply (fallback_passes_every_row choice rows x dt gamma eps cands Hsafe r Hr).
Qed.

End FallbackExact.

(** ** A safe state keeps every row's margin (used by qpmode's nonlinear check, c0 = None)

    The state is safe when every row accepts q̇ = 0 in floats (qpsafe.monitor.zero_accepted).
    With gamma > 0 and the row's inputs in range, that implies the exact d >= m: each clearance
    (d minus the point's radius, m = margin + radius) is at least the margin. *)
Lemma dot_ex_zeros (g : list R) (n : nat) : dot_ex 0 (combine g (zeros n)) = 0.
Proof.
  enough (forall acc, dot_ex acc (combine g (zeros n)) = acc) by auto.
  revert n. induction g as [|a g IH]; intros [|n] acc; simpl; try reflexivity.
  rewrite Rmult_0_r, Rplus_0_r. apply IH.
Qed.

Theorem safe_state_keeps_margin (choice : Z -> bool) (r : FRow) (dt gamma : R) :
  0 < gamma ->
  in_range (fg r) (zeros (length (fg r))) dt (fd r) (fm r) gamma ->
  zero_ok choice gamma eps r -> fm r <= fd r.
Proof.
  intros Hg Hr Hz.
  apply (zero_command_accepted choice r (length (fg r)) dt gamma eps) in Hz.
  pose proof (monitor_row_sound_constants choice _ _ _ _ _ _ Hr Hz) as H.
  unfold row_exact in H. rewrite dot_ex_zeros, Rmult_0_l in H.
  nra.
Qed.
