(** * What the per-tick model error E must cover.

    The QP's row is written with the linearised motion d(q + qdot dt) ~ d(q) - g.qdot dt,
    g = n^T J(q), on measured data.  The true distance D_k = d(q_k) moves by

        D_{k+1} = D_k - a_k + e_k,    e_k = e_lin + e_grad + e_track        (and d_hat = D + zeta)

    - e_lin: linearisation over one tick — proven below ([linearisation_error_half]): at most K h^2 / 2
      where h = |qdot| dt and K bounds how fast the directional derivative of d changes along the
      step (a Lipschitz constant of q -> n^T J(q); for a unit normal, that of the Jacobian).
    - e_grad: the row's g is computed (numpy, Pinocchio) from the measured state, not the true
      n^T J(q): a named hypothesis [gradient_error].
    - e_track: the joints do not move exactly qdot dt in one tick: a named hypothesis [tracking].
    - zeta: the distance the row uses is perceived (fixture registration, kinematic calibration):
      a named hypothesis [percept].

    [budget_invariant]: with E_lin + E_grad + E_track + gamma Z <= gamma m the true distance
    stays >= 0 at every tick. *)

From Coq Require Import Reals Lra Psatz.
From QPSafe Require Import Invariance.
Open Scope R_scope.

(** ** Linearisation over one tick (proven) *)
Section Linearisation.

(** phi t = d(q + t Delta) along the tick's step Delta = qdot dt, phi' its derivative;
    phi 0 = d(q), phi 1 = d(q + qdot dt), phi' 0 = grad d(q) . Delta = - (the row's left side). *)
Variables phi phi' : R -> R.
Variables K h : R.
Hypothesis phi_derivable : forall t, 0 <= t <= 1 -> derivable_pt_lim phi t (phi' t).
(** The derivative of d along the step changes by at most K t h^2 between 0 and t
    (|grad d(q + t Delta) - grad d(q)| <= K t |Delta| and |Delta| <= h). *)
Hypothesis gradient_lipschitz_along_step : forall t, 0 <= t <= 1 -> Rabs (phi' t - phi' 0) <= K * t * h ^ 2.

Theorem linearisation_error : Rabs (phi 1 - phi 0 - phi' 0) <= K * h ^ 2.
Proof.
  destruct (MVT_cor2 phi phi' 0 1 Rlt_0_1 phi_derivable) as (c & Hc & Hc01).
  replace (phi 1 - phi 0 - phi' 0) with (phi' c - phi' 0) by (rewrite Hc; ring).
  eapply Rle_trans; [apply gradient_lipschitz_along_step; lra|].
  assert (0 <= K * h ^ 2).
  { pose proof (gradient_lipschitz_along_step 0 ltac:(lra)) as H0.
    pose proof (gradient_lipschitz_along_step 1 ltac:(lra)) as H1.
    pose proof (Rabs_pos (phi' 1 - phi' 0)). lra. }
  nra.
Qed.

(** The sharper bound, K h^2 / 2, from the mean value theorem applied to
    psi(t) = phi t - phi' 0 t -+ (K h^2 / 2) t^2. *)
Theorem linearisation_error_half : Rabs (phi 1 - phi 0 - phi' 0) <= K * h ^ 2 / 2.
Proof.
  set (L := K * h ^ 2).
  assert (Hq : forall sg t, derivable_pt_lim (fun t => phi' 0 * t + sg * (L / 2) * t ^ 2) t
                              (phi' 0 + sg * L * t)).
  { intros sg t.
    replace (phi' 0 + sg * L * t) with (phi' 0 * 1 + sg * (L / 2) * (INR 2 * t ^ Init.Nat.pred 2))
      by (simpl; field).
    apply (derivable_pt_lim_plus (fun t => phi' 0 * t) (fun t => sg * (L / 2) * t ^ 2)).
    - apply (derivable_pt_lim_scal id (phi' 0) t 1). apply derivable_pt_lim_id.
    - apply (derivable_pt_lim_scal (fun t => t ^ 2) (sg * (L / 2)) t). apply derivable_pt_lim_pow. }
  assert (Hpsi : forall sg c, 0 <= c <= 1 ->
             derivable_pt_lim (fun t => phi t - (phi' 0 * t + sg * (L / 2) * t ^ 2)) c
                              (phi' c - (phi' 0 + sg * L * c))).
  { intros sg c Hc.
    apply (derivable_pt_lim_minus phi (fun t => phi' 0 * t + sg * (L / 2) * t ^ 2)).
    - apply phi_derivable. exact Hc.
    - apply Hq. }
  destruct (MVT_cor2 _ _ 0 1 Rlt_0_1 (Hpsi 1)) as (c1 & E1 & Hc1).
  destruct (MVT_cor2 _ _ 0 1 Rlt_0_1 (Hpsi (-1))) as (c2 & E2 & Hc2).
  pose proof (gradient_lipschitz_along_step c1 ltac:(lra)) as B1.
  pose proof (gradient_lipschitz_along_step c2 ltac:(lra)) as B2.
  apply abs_le_inv in B1. apply abs_le_inv in B2.
  replace (K * c1 * h ^ 2) with (L * c1) in B1 by (unfold L; ring).
  replace (K * c2 * h ^ 2) with (L * c2) in B2 by (unfold L; ring).
  simpl in E1, E2. apply abs_le. split; lra.
Qed.

End Linearisation.

(** ** Between ticks: the dip of the arc below the chord (proven)

    Along the joint-space segment q + t Delta, t in [0, 1], the distance phi t is at least the
    chord (1 - t) phi 0 + t phi 1 minus (K h^2 / 2) t (1 - t) <= K h^2 / 8, when phi' is
    K h^2-Lipschitz on [0, 1] (the same constant as above, now between any two points). *)
Section Arc.

Variables phi phi' : R -> R.
Variables K h : R.
Hypothesis phi_derivable : forall t, 0 <= t <= 1 -> derivable_pt_lim phi t (phi' t).
Hypothesis gradient_lipschitz_on_step :
  forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> Rabs (phi' t - phi' s) <= K * h ^ 2 * Rabs (t - s).

Theorem arc_dip (t : R) : 0 <= t <= 1 ->
  (1 - t) * phi 0 + t * phi 1 - K * h ^ 2 / 2 * (t * (1 - t)) <= phi t.
Proof.
  intros Ht. set (L := K * h ^ 2).
  set (chord := phi 1 - phi 0).
  (* psi t = phi t - phi 0 - chord t + L/2 t (1 - t); psi 0 = psi 1 = 0, psi' nonincreasing *)
  set (psi := fun t => phi t - (phi 0 + chord * t - L / 2 * (t * (1 - t)))).
  set (psi' := fun t => phi' t - (chord - L / 2 * (1 - 2 * t))).
  assert (Hd : forall c, 0 <= c <= 1 -> derivable_pt_lim psi c (psi' c)).
  { intros c Hc. unfold psi, psi'.
    apply (derivable_pt_lim_minus phi (fun t => phi 0 + chord * t - L / 2 * (t * (1 - t)))).
    - apply phi_derivable. exact Hc.
    - replace (chord - L / 2 * (1 - 2 * c))
        with (0 + chord * 1 - L / 2 * (1 * (1 - c) + c * (0 - 1))) by ring.
      apply (derivable_pt_lim_minus (fun t => phi 0 + chord * t) (fun t => L / 2 * (t * (1 - t)))).
      + apply (derivable_pt_lim_plus (fct_cte (phi 0)) (fun t => chord * t)).
        * apply derivable_pt_lim_const.
        * apply (derivable_pt_lim_scal id chord c 1). apply derivable_pt_lim_id.
      + apply (derivable_pt_lim_scal (fun t => t * (1 - t)) (L / 2) c).
        apply (derivable_pt_lim_mult id (fun t => 1 - t)).
        * apply derivable_pt_lim_id.
        * apply (derivable_pt_lim_minus (fct_cte 1) id). apply derivable_pt_lim_const.
          apply derivable_pt_lim_id. }
  assert (Hmono : forall a b, 0 <= a <= b -> b <= 1 -> psi' b <= psi' a).
  { intros a b Hab Hb. unfold psi'.
    pose proof (gradient_lipschitz_on_step a b ltac:(lra) ltac:(lra)) as H.
    rewrite (Rabs_right (b - a)) in H by lra. apply abs_le_inv in H. fold L in H. lra. }
  assert (H0 : psi 0 = 0) by (unfold psi; ring).
  assert (H1 : psi 1 = 0) by (unfold psi, chord; ring).
  enough (0 <= psi t) by (unfold psi, chord in H; lra).
  destruct (Req_dec t 0) as [->|Ht0]; [lra|].
  destruct (Req_dec t 1) as [->|Ht1]; [lra|].
  destruct (MVT_cor2 psi psi' 0 t ltac:(lra) ltac:(intros; apply Hd; lra)) as (a & Ea & Ha).
  destruct (MVT_cor2 psi psi' t 1 ltac:(lra) ltac:(intros; apply Hd; lra)) as (b & Eb & Hb).
  pose proof (Hmono a b ltac:(lra) ltac:(lra)) as Hab.
  rewrite H0 in Ea. rewrite H1 in Eb.
  (* psi t = psi' a t and - psi t = psi' b (1 - t), psi' b <= psi' a *)
  assert (Htt : 0 <= t * (1 - t)) by nra.
  assert (E1 : psi t * (1 - t) = psi' a * (t * (1 - t)))
    by (replace (psi t) with (psi' a * t) by lra; ring).
  assert (E2 : - psi t * t = psi' b * (t * (1 - t)))
    by (replace (psi t) with (- (psi' b * (1 - t))) by lra; ring).
  assert (psi' b * (t * (1 - t)) <= psi' a * (t * (1 - t))) by (apply Rmult_le_compat_r; lra).
  lra.
Qed.

Corollary arc_min (t : R) : 0 <= K -> 0 <= t <= 1 ->
  Rmin (phi 0) (phi 1) - K * h ^ 2 / 8 <= phi t.
Proof.
  intros HK Ht. pose proof (arc_dip t Ht) as H.
  assert (HL : 0 <= K * h ^ 2) by (apply Rmult_le_pos; [exact HK|apply pow2_ge_0]).
  assert (Hq : t * (1 - t) <= / 4) by (pose proof (pow2_ge_0 (t - / 2)); nra).
  assert (Hm0 : Rmin (phi 0) (phi 1) <= phi 0) by apply Rmin_l.
  assert (Hm1 : Rmin (phi 0) (phi 1) <= phi 1) by apply Rmin_r.
  assert (Hc : Rmin (phi 0) (phi 1) <= (1 - t) * phi 0 + t * phi 1) by nra.
  assert (K * h ^ 2 / 2 * (t * (1 - t)) <= K * h ^ 2 / 8) by nra.
  lra.
Qed.

End Arc.

(** ** The error budget of one row (trajectory form) *)
Section Budget.

Variables gamma m : R.
(** D k = d(q_k) the true distance; Dpred k = d(q_k + qdot_k dt), where the commanded step would
    take it; dhat k the perceived distance the row uses; a k the row's left side, computed on the
    row's g; a_true k = n^T J(q_k) qdot_k dt, the same with the true gradient. *)
Variables D Dpred dhat a a_true : nat -> R.
Variables E_lin E_grad E_track Z : R.

Hypothesis gamma_range : 0 <= gamma <= 1.
Hypothesis linearisation : forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error : forall k, Rabs (a_true k - a k) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
Hypothesis row : forall k, a k <= gamma * (dhat k - m).
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * m.

Theorem budget_invariant : 0 <= D O -> forall k, 0 <= D k.
Proof.
  intros H0 k. induction k as [|k IH]; [exact H0|].
  pose proof (linearisation k) as H1. pose proof (gradient_error k) as H2.
  pose proof (tracking k) as H3. pose proof (percept k) as H4. pose proof (row k) as H5.
  apply abs_le_inv in H1, H2, H3, H4.
  assert (gamma * (dhat k - D k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
  nra.
Qed.

End Budget.

(** The linearisation hypothesis of the budget, from the proven bound: E_lin = K H^2 / 2 when
    every tick's step satisfies the hypotheses of [linearisation_error_half] with h_k <= H. *)
Corollary linearisation_budget (phi phi' : nat -> R -> R) (K H : R) (h : nat -> R)
    (D Dpred a_true : nat -> R) :
  0 <= K ->
  (forall k t, 0 <= t <= 1 -> derivable_pt_lim (phi k) t (phi' k t)) ->
  (forall k t, 0 <= t <= 1 -> Rabs (phi' k t - phi' k 0) <= K * t * h k ^ 2) ->
  (forall k, 0 <= h k <= H) ->
  (forall k, phi k 0 = D k /\ phi k 1 = Dpred k /\ phi' k 0 = - a_true k) ->
  forall k, Rabs (Dpred k - (D k - a_true k)) <= K * H ^ 2 / 2.
Proof.
  intros HK Hd HL Hh Hphi k. destruct (Hphi k) as (E0 & E1 & E2).
  replace (Dpred k - (D k - a_true k)) with (phi k 1 - phi k 0 - phi' k 0)
    by (rewrite E0, E1, E2; ring).
  eapply Rle_trans; [apply (linearisation_error_half (phi k) (phi' k) K (h k)); auto|].
  destruct (Hh k). unfold Rdiv. apply Rmult_le_compat_r; [lra|].
  apply Rmult_le_compat_l; [exact HK|]. apply pow_incr. lra.
Qed.
