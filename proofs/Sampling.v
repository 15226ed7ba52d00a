(** * The monitor's nonlinear check samples the tick (qpsafe.qpmode, [QPController._clear]).

    Along one tick the control point follows p(q + tau x dt), tau in [0, 1]; its clearance to a
    fixture, f tau, is D-Lipschitz in tau with D = dt . reach . |x|_1 (each clearance is 1-Lipschitz
    in the point, |dp/dq_i| <= reach for a revolute joint — a named hypothesis here).  The code
    accepts when f (j/N) >= D/(2N) for j = 0..N.  [sampled_path_clear]: then f tau >= 0 for every
    tau in [0, 1], i.e. the whole path between the ticks is clear. *)

From Coq Require Import Reals Lra Psatz.
Open Scope R_scope.

Lemma abs_le_inv' (x y : R) : Rabs x <= y -> - y <= x <= y.
Proof. unfold Rabs. destruct (Rcase_abs x); lra. Qed.

Lemma unit_cover : forall (n : nat) (x : R), 0 <= x <= INR (S n) ->
  exists j, (j <= n)%nat /\ INR j <= x <= INR j + 1.
Proof.
  induction n as [|n IH]; intros x Hx.
  - exists O. simpl in *. split; [lia|lra].
  - destruct (Rle_lt_dec x (INR (S n))) as [Hle|Hgt].
    + destruct (IH x) as (j & Hj & Hjx); [lra|]. exists j. split; [lia|exact Hjx].
    + exists (S n). split; [lia|]. rewrite (S_INR (S n)) in Hx. lra.
Qed.

Section Sampled.

Variables (f : R -> R) (D : R) (N : nat).
Hypothesis D_nonneg : 0 <= D.
Hypothesis N_pos : (0 < N)%nat.
(** The clearance along the tick's path is D-Lipschitz in tau. *)
Hypothesis path_lipschitz :
  forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> Rabs (f s - f t) <= D * Rabs (s - t).
(** What the code checks: every sample j/N, j = 0..N, has clearance >= D/(2N). *)
Hypothesis samples_clear : forall j, (j <= N)%nat -> D / (2 * INR N) <= f (INR j / INR N).

Theorem sampled_path_clear (t : R) : 0 <= t <= 1 -> 0 <= f t.
Proof.
  intros Ht.
  assert (Hn : 0 < INR N) by (apply lt_0_INR; exact N_pos).
  destruct N as [|n] eqn:EN; [lia|].
  destruct (unit_cover n (t * INR (S n))) as (j & Hj & Hx).
  { split; [nra|]. nra. }
  set (nn := INR (S n)) in *.
  assert (Hjn : INR j + 1 <= nn) by (unfold nn; rewrite <- S_INR; apply le_INR; lia).
  assert (Hj0 : 0 <= INR j) by apply pos_INR.
  (* the two samples around t: a = j/N, b = (j+1)/N *)
  assert (Ha : 0 <= INR j / nn <= 1).
  { split; [apply Rmult_le_pos; [lra|left; apply Rinv_0_lt_compat; lra]|].
    apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  assert (Hb : 0 <= INR (S j) / nn <= 1).
  { rewrite S_INR. split; [apply Rmult_le_pos; [lra|left; apply Rinv_0_lt_compat; lra]|].
    apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  assert (Hhalf : D * (/ 2 * / nn) = D / (2 * nn)) by (field; lra).
  destruct (Rle_lt_dec (t * nn - INR j) (/ 2)) as [Hl|Hr].
  - (* t is within 1/(2N) above a *)
    pose proof (path_lipschitz t (INR j / nn) Ht Ha) as L.
    pose proof (samples_clear j ltac:(lia)) as S0.
    assert (Hd : Rabs (t - INR j / nn) <= / 2 * / nn).
    { replace (t - INR j / nn) with ((t * nn - INR j) * / nn) by (field; lra).
      rewrite Rabs_mult, (Rabs_right (/ nn)) by (left; apply Rinv_0_lt_compat; lra).
      apply Rmult_le_compat_r; [left; apply Rinv_0_lt_compat; lra|].
      unfold Rabs. destruct (Rcase_abs _); lra. }
    assert (D * Rabs (t - INR j / nn) <= D / (2 * nn)) by (rewrite <- Hhalf; apply Rmult_le_compat_l; lra).
    apply abs_le_inv' in L. lra.
  - (* t is within 1/(2N) below b *)
    pose proof (path_lipschitz t (INR (S j) / nn) Ht Hb) as L.
    pose proof (samples_clear (S j) ltac:(lia)) as S1.
    assert (Hd : Rabs (t - INR (S j) / nn) <= / 2 * / nn).
    { rewrite S_INR. replace (t - (INR j + 1) / nn) with ((t * nn - INR j - 1) * / nn) by (field; lra).
      rewrite Rabs_mult, (Rabs_right (/ nn)) by (left; apply Rinv_0_lt_compat; lra).
      apply Rmult_le_compat_r; [left; apply Rinv_0_lt_compat; lra|].
      unfold Rabs. destruct (Rcase_abs _); lra. }
    assert (D * Rabs (t - INR (S j) / nn) <= D / (2 * nn)) by (rewrite <- Hhalf; apply Rmult_le_compat_l; lra).
    apply abs_le_inv' in L. lra.
Qed.

End Sampled.
