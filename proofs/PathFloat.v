(** * The path check in floating point (qpsafe.qpmode.QPMode._clear).

    The code computes the path bound D = dt * (w . |qdot|) in binary64 and accepts a piece when
    fl(c_a + c_b) >= fl(D / N), c_a, c_b the computed clearances at the piece's ends (at tau = 0 a
    lower bound of the start's clearances).  Sampling.v [paired_samples_clear] and Reach.v /
    Capsule.v prove the exact-real check; here its float evaluation is bounded:

    - [path_D_float]: the float D (the sum left to right, as row_holds evaluates its sum, then the
      product with dt; weights |w_i| <= 2 m/rad, |qdot_i| <= 4 rad/s, at most 7 joints,
      0 <= dt <= 1/8 s) is within eD = 7 c / 8 + 57 u / 8 + h (about 1.3e-14 m) of the exact D;
    - [paired_clear_float]: if every computed clearance is within ef of the exact one, the
      computed D within eDh of the exact D, and every piece passes the float comparison, the exact
      clearance is >= -(ef + (eDh + 24 u + 2 h)/2) on the whole tick ([path_float_slack]): with
      eDh = eD the float check lets the path in by at most ef + 8e-15 m.  ef (Pinocchio's float
      forward kinematics and the float distance) is a named hypothesis, not bounded here. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From Flocq Require Import Core.
From QPSafe Require Import Constants Monitor Sampling.
Import ListNotations.
Open Scope R_scope.

Section PathFloat.

Variable choice : Z -> bool.

(** u = 2^-53, h = 2^-60, c = 2^-46: Monitor.v's constants. *)
Local Notation u := (/ 9007199254740992).
Local Notation h := (/ 1152921504606846976).
Local Notation c := (/ 70368744177664).

Definition eD : R := 7 * c / 8 + u * (57 / 8) + h.

(** The code's D: rnd(fl(sum_i w_i |qdot_i|) * dt). *)
Definition D_fl (w qa : list R) (dt : R) : R := rnd choice (dot_fl choice 0 (combine w qa) * dt).
Definition D_ex (w qa : list R) (dt : R) : R := dot_ex 0 (combine w qa) * dt.

Theorem path_D_float (w qa : list R) (dt : R) :
  (length w <= 7)%nat ->
  Forall (fun x => Rabs x <= 2) w -> Forall (fun x => Rabs x <= 4) qa -> 0 <= dt <= / 8 ->
  Rabs (D_fl w qa dt - D_ex w qa dt) <= eD.
Proof.
  intros Hn Hw Hq Hdt. unfold D_fl, D_ex, eD.
  set (l := combine w qa).
  assert (Hl : (0 + length l <= 7)%nat) by (unfold l; rewrite combine_length; lia).
  destruct (dot_err choice l 0 0 0 (combine_bounds w qa Hw Hq) Hl) as [HS Herr];
    [simpl; rewrite Rabs_R0; lra | simpl; rewrite Rminus_0_r, Rabs_R0; lra |].
  assert (HL7 : INR (0 + length l) <= 7)
    by (replace 7 with (INR 7) by (simpl; lra); apply le_INR; exact Hl).
  set (S := dot_ex 0 l) in *. set (s := dot_fl choice 0 l) in *.
  assert (H1 : Rabs ((s - S) * dt) <= (7 * c) * / 8).
  { apply abs_mul_le; [|apply Rabs_le; lra]. eapply Rle_trans; [exact Herr|]. nra. }
  assert (Hs : Rabs s <= 57).
  { apply Rabs_le_inv in Herr. apply Rabs_le_inv in HS. apply Rabs_le. split; nra. }
  assert (H2 : Rabs (s * dt) <= 57 * / 8) by (apply abs_mul_le; [exact Hs|apply Rabs_le; lra]).
  pose proof (rnd_close choice _ _ H2) as H3.
  replace ((s - S) * dt) with (s * dt - S * dt) in H1 by ring.
  apply Rabs_le_inv in H1. apply Rabs_le_inv in H3. apply Rabs_le. split; lra.
Qed.

(** ** The paired rule on computed values

    f: the exact clearance along the tick (D-Lipschitz: Reach.v, Capsule.v), fh its computed values
    at the samples (within ef), Dh the computed D (within eD of D); the code's comparison
    fl(fh a + fh b) >= fl(Dh / N) on every piece; magnitudes below 4 m. *)
Definition path_float_slack (ef eDh : R) : R := ef + (eDh + 24 * u + 2 * h) / 2.

Theorem paired_clear_float (f fh : R -> R) (D Dh ef eDh : R) (N : nat) :
  (0 < N)%nat ->
  (forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> Rabs (f s - f t) <= D * Rabs (s - t)) ->
  (forall j, (j <= N)%nat -> Rabs (fh (INR j / INR N) - f (INR j / INR N)) <= ef) ->
  (forall j, (j <= N)%nat -> Rabs (fh (INR j / INR N)) <= 4) ->
  Rabs (Dh - D) <= eDh -> Rabs Dh <= 8 ->
  (forall j, (j < N)%nat ->
     rnd choice (Dh / INR N) <= rnd choice (fh (INR j / INR N) + fh (INR (S j) / INR N))) ->
  forall t, 0 <= t <= 1 -> - path_float_slack ef eDh <= f t.
Proof.
  intros HN Hlip Hf Hb HD HDb Hp t Ht.
  assert (Hn1 : 1 <= INR N) by (replace 1 with (INR 1) by reflexivity; apply le_INR; lia).
  set (k := path_float_slack ef eDh).
  enough (0 <= f t + k) by lra.
  apply (paired_samples_clear (fun t => f t + k) D N HN); [| |exact Ht].
  - intros s t' Hs Ht'. replace (f s + k - (f t' + k)) with (f s - f t') by ring. apply Hlip; assumption.
  - intros j Hj. cbv beta.
    pose proof (Hf j ltac:(lia)) as F1. pose proof (Hf (S j) ltac:(lia)) as F2.
    pose proof (Hb j ltac:(lia)) as B1. pose proof (Hb (S j) ltac:(lia)) as B2.
    pose proof (Hp j Hj) as P.
    set (a := fh (INR j / INR N)) in *. set (b := fh (INR (S j) / INR N)) in *.
    assert (Hab : Rabs (a + b) <= 8) by (apply Rabs_le_inv in B1; apply Rabs_le_inv in B2; apply Rabs_le; lra).
    assert (HDN : Rabs (Dh / INR N) <= 8).
    { unfold Rdiv. rewrite Rabs_mult, Rabs_inv, (Rabs_right (INR N)) by lra.
      apply Rle_trans with (Rabs Dh * 1); [|lra].
      apply Rmult_le_compat_l; [apply Rabs_pos|]. rewrite <- Rinv_1. apply Rinv_le_contravar; lra. }
    pose proof (rnd_close choice _ _ Hab) as R1. pose proof (rnd_close choice _ _ HDN) as R2.
    apply Rabs_le_inv in R1, R2, F1, F2, HD.
    assert (HDN' : (D - Dh) / INR N <= eDh).
    { apply Rmult_le_reg_r with (INR N); [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l by lra.
      assert (0 <= eDh) by lra. nra. }
    assert (Hsplit : D / INR N = Dh / INR N + (D - Dh) / INR N) by (field; lra).
    unfold k, path_float_slack. lra.
Qed.

End PathFloat.
