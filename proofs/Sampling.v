(** * The monitor's nonlinear check samples the tick (qpsafe.qpmode, [QPController._clear]).

    Along one tick the control point follows p(q + tau x dt), tau in [0, 1]; its clearance to a
    fixture, f tau, is D-Lipschitz in tau with D = dt . reach . |x|_1 (each clearance is 1-Lipschitz
    in the point, |dp/dq_i| <= reach for a revolute joint — a named hypothesis here).  The code
    accepts when f (j/N) >= D/(2N) for j = 0..N.  [sampled_path_clear]: then f tau >= 0 for every
    tau in [0, 1], i.e. the whole path between the ticks is clear. *)

From Coq Require Import Reals Lra Psatz List.
From QPSafe Require Import Invariance.
Import ListNotations.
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

(** ** The paired rule the code checks (qpsafe.qpmode.QPMode._clear)

    On each piece [j/N, (j+1)/N] the code accepts when f (j/N) + f ((j+1)/N) >= D/N.  For tau in
    the piece, f tau >= f a - D (tau - a) and f tau >= f b - D (b - tau); adding them,
    2 f tau >= f a + f b - D (b - a) = f a + f b - D/N >= 0.  Weaker than [samples_clear] on each
    sample (a point leaving a face at the piece's start needs only f b >= D/N - f a), and the same
    conclusion: the whole path is clear. *)
Section Paired.

Variables (f : R -> R) (D : R) (N : nat).
Hypothesis D_nonneg : 0 <= D.
Hypothesis N_pos : (0 < N)%nat.
Hypothesis path_lipschitz :
  forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> Rabs (f s - f t) <= D * Rabs (s - t).
(** What the code checks: each piece's two end samples add up to at least D/N. *)
Hypothesis pieces_clear :
  forall j, (j < N)%nat -> D / INR N <= f (INR j / INR N) + f (INR (S j) / INR N).

Theorem paired_samples_clear (t : R) : 0 <= t <= 1 -> 0 <= f t.
Proof.
  intros Ht.
  assert (Hn : 0 < INR N) by (apply lt_0_INR; exact N_pos).
  destruct N as [|n] eqn:EN; [lia|].
  destruct (unit_cover n (t * INR (S n))) as (j & Hj & Hx).
  { split; [nra|]. nra. }
  set (nn := INR (S n)) in *.
  assert (Hjn : INR j + 1 <= nn) by (unfold nn; rewrite <- S_INR; apply le_INR; lia).
  assert (Hj0 : 0 <= INR j) by apply pos_INR.
  assert (Hinv : 0 < / nn) by (apply Rinv_0_lt_compat; lra).
  assert (Ha : 0 <= INR j / nn <= 1).
  { split; [apply Rmult_le_pos; lra|].
    apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  assert (Hb : 0 <= INR (S j) / nn <= 1).
  { rewrite S_INR. split; [apply Rmult_le_pos; lra|].
    apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  (* t lies in the piece: a <= t <= b *)
  assert (Hta : INR j / nn <= t).
  { apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  assert (Htb : t <= INR (S j) / nn).
  { rewrite S_INR. apply Rmult_le_reg_r with nn; [lra|]. unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
  pose proof (path_lipschitz t (INR j / nn) Ht Ha) as La.
  pose proof (path_lipschitz t (INR (S j) / nn) Ht Hb) as Lb.
  rewrite (Rabs_right (t - INR j / nn)) in La by lra.
  rewrite (Rabs_left1 (t - INR (S j) / nn)) in Lb by lra.
  apply abs_le_inv' in La. apply abs_le_inv' in Lb.
  pose proof (pieces_clear j ltac:(lia)) as P.
  assert (Hw : INR (S j) / nn - INR j / nn = / nn) by (rewrite S_INR; field; lra).
  assert (HD : D / nn = D * / nn) by reflexivity.
  assert (E : D * (t - INR j / nn) + D * - (t - INR (S j) / nn) = D * / nn).
  { rewrite <- Hw. ring. }
  lra.
Qed.

End Paired.

(** ** The clearances are 1-Lipschitz in the point (max-norm, hence also Euclidean)

    qpsafe.monitor.barriers: a keep-out box's clearance is the max over its faces of the outside
    distance, the workspace's the min over its faces of the inside distance (minus the point's
    radius, a constant).  Each face distance moves by at most the largest coordinate change, and
    max and min keep that bound: with the path's own bound |p(s) - p(t)|_max <= D |s - t| (the
    hypothesis of [sampled_path_clear] left to the kinematics, |dp/dq_i| <= reach), the clearance
    along the path is D-Lipschitz. *)

Definition vsub (a b : V3) : V3 := mkV3 (vx a - vx b) (vy a - vy b) (vz a - vz b).
Definition ninf (a : V3) : R := Rmax (Rabs (vx a)) (Rmax (Rabs (vy a)) (Rabs (vz a))).

Lemma Rmax_lip (a a' c c' e : R) :
  Rabs (a - a') <= e -> Rabs (c - c') <= e -> Rabs (Rmax a c - Rmax a' c') <= e.
Proof.
  intros H1 H2. apply abs_le_inv' in H1. apply abs_le_inv' in H2.
  unfold Rmax. destruct (Rle_dec a c), (Rle_dec a' c'); unfold Rabs; destruct (Rcase_abs _); lra.
Qed.

Lemma Rmin_lip (a a' c c' e : R) :
  Rabs (a - a') <= e -> Rabs (c - c') <= e -> Rabs (Rmin a c - Rmin a' c') <= e.
Proof.
  intros H1 H2. apply abs_le_inv' in H1. apply abs_le_inv' in H2.
  unfold Rmin. destruct (Rle_dec a c), (Rle_dec a' c'); unfold Rabs; destruct (Rcase_abs _); lra.
Qed.

Lemma ninf_bounds (a : V3) :
  Rabs (vx a) <= ninf a /\ Rabs (vy a) <= ninf a /\ Rabs (vz a) <= ninf a.
Proof.
  unfold ninf. repeat split.
  - apply Rmax_l.
  - eapply Rle_trans; [apply Rmax_l|apply Rmax_r].
  - eapply Rle_trans; [apply Rmax_r|apply Rmax_r].
Qed.

Lemma face_lip (f : Face) (b : Box) (p p' : V3) :
  In f (faces_in b) \/ In f (faces_out b) -> Rabs (dist f p - dist f p') <= ninf (vsub p p').
Proof.
  intros Hf. destruct (ninf_bounds (vsub p p')) as (Hx & Hy & Hz).
  destruct p as [x y z], p' as [x' y' z']. unfold vsub in *; simpl in *.
  apply abs_le_inv' in Hx. apply abs_le_inv' in Hy. apply abs_le_inv' in Hz.
  destruct Hf as [Hf|Hf]; repeat destruct Hf as [<-|Hf]; try contradiction;
    unfold dist, dot, vneg, vscale, ex, ey, ez; simpl; unfold Rabs; destruct (Rcase_abs _); lra.
Qed.

(** The keep-out clearance (max over the six faces) and the workspace clearance (min). *)
Definition clear_out (b : Box) (p : V3) : R :=
  match faces_out b with
  | [f1; f2; f3; f4; f5; f6] =>
      Rmax (dist f1 p) (Rmax (dist f2 p) (Rmax (dist f3 p) (Rmax (dist f4 p) (Rmax (dist f5 p) (dist f6 p)))))
  | _ => 0
  end.

Definition clear_in (b : Box) (p : V3) : R :=
  match faces_in b with
  | [f1; f2; f3; f4; f5; f6] =>
      Rmin (dist f1 p) (Rmin (dist f2 p) (Rmin (dist f3 p) (Rmin (dist f4 p) (Rmin (dist f5 p) (dist f6 p)))))
  | _ => 0
  end.

Theorem clearance_lipschitz (b : Box) (p p' : V3) :
  Rabs (clear_out b p - clear_out b p') <= ninf (vsub p p') /\
  Rabs (clear_in b p - clear_in b p') <= ninf (vsub p p').
Proof.
  split.
  - unfold clear_out. simpl.
    repeat apply Rmax_lip; apply (face_lip _ b); right; simpl; tauto.
  - unfold clear_in. simpl.
    repeat apply Rmin_lip; apply (face_lip _ b); left; simpl; tauto.
Qed.

(** With the path's bound |p(s) - p(t)|_max <= D |s - t|, a clearance minus a radius along the
    path is D-Lipschitz: the hypothesis [path_lipschitz] of [sampled_path_clear]. *)
Corollary path_clearance_lipschitz (b : Box) (path : R -> V3) (D r : R) :
  (forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> ninf (vsub (path s) (path t)) <= D * Rabs (s - t)) ->
  forall s t, 0 <= s <= 1 -> 0 <= t <= 1 ->
    Rabs ((clear_out b (path s) - r) - (clear_out b (path t) - r)) <= D * Rabs (s - t) /\
    Rabs ((clear_in b (path s) - r) - (clear_in b (path t) - r)) <= D * Rabs (s - t).
Proof.
  intros Hp s t Hs Ht.
  replace ((clear_out b (path s) - r) - (clear_out b (path t) - r))
    with (clear_out b (path s) - clear_out b (path t)) by ring.
  replace ((clear_in b (path s) - r) - (clear_in b (path t) - r))
    with (clear_in b (path s) - clear_in b (path t)) by ring.
  destruct (clearance_lipschitz b (path s) (path t)) as [H1 H2].
  specialize (Hp s t Hs Ht). split; lra.
Qed.
