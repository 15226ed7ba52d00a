(** * The path bound D and the curvature K from the arm's geometry (qpsafe.qpmode.reach_weights).

    A serial chain of revolute joints, as Pinocchio builds it (qpsafe.arm, Arm.from_dh): joint i
    sits at the placement (P_i, t_i) in the frame of joint i - 1 (after that joint's rotation),
    P_i a rotation (orthogonal), and turns about its own z axis; the point is fixed at t_f in the
    frame of its parent joint.  Its position, in the frame before the first joint, is

        p(q) = t_1 + P_1 Rz(q_1) (t_2 + P_2 Rz(q_2) ( ... (t_n + P_n Rz(q_n) t_f)))      ([ppos])

    (any revolute axis is z after a rotation folded into the placements).  Along one tick's
    joint-space segment q + tau Delta, tau in [0, 1]:

    - [chain_reach]: |p| <= |t_1| + ... + |t_n| + |t_f| (the chain's length);
    - [chain_lipschitz]: |p(s) - p(t)| <= (sum_i w_i |Delta_i|) |s - t| with
      w_i = |t_{i+1}| + ... + |t_n| + |t_f| ([weights]: the offsets beyond joint i — what
      [reach_weights] sums), i.e. |dp/dq_i| <= w_i: the hypothesis [path_lipschitz] of Sampling.v,
      discharged ([reach_paired_clear]: the code's paired rule with D = dt sum_i w_i |qdot_i| makes the
      whole tick's path clear);
    - [chain_derivative], [chain_speed]: p is differentiable along the segment with derivative
      [pvel] (the Jacobian applied to Delta), |pvel| <= sum_i w_i |Delta_i|;
    - [chain_velocity_lipschitz]: |pvel(s) - pvel(t)| <= C |s - t|,
      C = sum_{i,k} |Delta_i| |Delta_k| w_max(i,k) ([curv]);
    - [curvature_bound]: C <= (sum_i w_i) |Delta|^2 (w is nonincreasing along the chain, so
      w_max(i,k) <= sqrt(w_i w_k), then Cauchy-Schwarz): K = sum_i w_i bounds the curvature of
      Errors.v in the Euclidean norm of the step;
    - [geometric_linearisation]: for a face with unit normal, the linearisation error of one tick is
      at most K h^2 / 2 with that K (Errors.v [linearisation_error_half] with its hypotheses
      discharged), and [geometric_linearisation_budget]: E_lin = K H^2 / 2 along a trajectory. *)

From Coq Require Import Reals Lra Psatz List.
From QPSafe Require Import Invariance Errors Sampling Budget.
Import ListNotations.
Open Scope R_scope.

(** ** Vectors: norm, triangle inequality, Cauchy-Schwarz *)

Definition nsq (a : V3) : R := vx a * vx a + vy a * vy a + vz a * vz a.

Lemma nsq_nonneg (a : V3) : 0 <= nsq a.
Proof. unfold nsq. nra. Qed.

Lemma vnorm_nonneg (a : V3) : 0 <= vnorm a.
Proof. apply sqrt_pos. Qed.

Lemma vnorm_sq (a : V3) : vnorm a * vnorm a = nsq a.
Proof. unfold vnorm. rewrite sqrt_sqrt; [reflexivity|]. apply (nsq_nonneg a). Qed.

(** x <= vnorm b from x^2 <= nsq b. *)
Lemma le_vnorm (x : R) (b : V3) : 0 <= x -> x * x <= nsq b -> x <= vnorm b.
Proof.
  intros Hx H. unfold vnorm. rewrite <- (sqrt_square x Hx). apply sqrt_le_1_alt. exact H.
Qed.

Lemma vnorm_le (a : V3) (y : R) : 0 <= y -> nsq a <= y * y -> vnorm a <= y.
Proof.
  intros Hy H. unfold vnorm. rewrite <- (sqrt_square y Hy). apply sqrt_le_1_alt. exact H.
Qed.

Lemma cauchy_schwarz (a b : V3) : Rabs (dot a b) <= vnorm a * vnorm b.
Proof.
  pose proof (vnorm_nonneg a). pose proof (vnorm_nonneg b).
  apply Rsqr_incr_0_var; [|apply Rmult_le_pos; assumption].
  rewrite <- Rsqr_abs. unfold Rsqr.
  replace (vnorm a * vnorm b * (vnorm a * vnorm b)) with ((vnorm a * vnorm a) * (vnorm b * vnorm b)) by ring.
  rewrite !vnorm_sq. destruct a as [a1 a2 a3], b as [b1 b2 b3]. unfold dot, nsq; simpl.
  (* Lagrange's identity *)
  assert (E : (a1 * a1 + a2 * a2 + a3 * a3) * (b1 * b1 + b2 * b2 + b3 * b3)
              - (a1 * b1 + a2 * b2 + a3 * b3) * (a1 * b1 + a2 * b2 + a3 * b3)
              = (a1 * b2 - a2 * b1) * (a1 * b2 - a2 * b1) + (a1 * b3 - a3 * b1) * (a1 * b3 - a3 * b1)
                + (a2 * b3 - a3 * b2) * (a2 * b3 - a3 * b2)) by ring.
  pose proof (Rle_0_sqr (a1 * b2 - a2 * b1)). pose proof (Rle_0_sqr (a1 * b3 - a3 * b1)).
  pose proof (Rle_0_sqr (a2 * b3 - a3 * b2)). unfold Rsqr in *. lra.
Qed.

Lemma vnorm_triangle (a b : V3) : vnorm (vadd a b) <= vnorm a + vnorm b.
Proof.
  pose proof (vnorm_nonneg a). pose proof (vnorm_nonneg b).
  apply vnorm_le; [lra|].
  pose proof (cauchy_schwarz a b) as C. apply abs_le_inv in C.
  assert (E : nsq (vadd a b) = nsq a + 2 * dot a b + nsq b)
    by (destruct a, b; unfold nsq, dot, vadd; simpl; ring).
  rewrite E, <- !vnorm_sq. nra.
Qed.

Definition vzero : V3 := mkV3 0 0 0.

Lemma vnorm_zero : vnorm vzero = 0.
Proof. unfold vnorm, vzero; simpl. replace (0 * 0 + 0 * 0 + 0 * 0) with 0 by ring. apply sqrt_0. Qed.

Lemma vnorm_scale (s : R) (a : V3) : vnorm (vscale s a) = Rabs s * vnorm a.
Proof.
  unfold vnorm, vscale; simpl.
  replace (s * vx a * (s * vx a) + s * vy a * (s * vy a) + s * vz a * (s * vz a))
    with ((s * s) * (vx a * vx a + vy a * vy a + vz a * vz a)) by ring.
  rewrite sqrt_mult_alt by nra. f_equal. change (s * s) with (Rsqr s). apply sqrt_Rsqr_abs.
Qed.

Lemma vsub_add (a b c : V3) : vsub (vadd c a) (vadd c b) = vsub a b.
Proof. destruct a, b, c. unfold vsub, vadd; simpl. f_equal; ring. Qed.

Lemma vsub_split (a b c : V3) : vsub a b = vadd (vsub a c) (vsub c b).
Proof. destruct a, b, c. unfold vsub, vadd; simpl. f_equal; ring. Qed.

Lemma vnorm_vsub_le (a b : V3) : vnorm (vsub a b) <= vnorm a + vnorm b.
Proof.
  replace (vsub a b) with (vadd a (vscale (-1) b))
    by (destruct a, b; unfold vsub, vadd, vscale; simpl; f_equal; ring).
  eapply Rle_trans; [apply vnorm_triangle|]. rewrite vnorm_scale.
  rewrite (Rabs_left (-1)) by lra. lra.
Qed.

(** ** Rotations *)

(** A 3x3 matrix, by rows, and its action. *)
Record M3 := mkM3 { a11 : R; a12 : R; a13 : R; a21 : R; a22 : R; a23 : R; a31 : R; a32 : R; a33 : R }.

Definition mv (P : M3) (v : V3) : V3 :=
  mkV3 (a11 P * vx v + a12 P * vy v + a13 P * vz v)
       (a21 P * vx v + a22 P * vy v + a23 P * vz v)
       (a31 P * vx v + a32 P * vy v + a33 P * vz v).

(** P^T P = I: the columns are orthonormal. *)
Definition orthogonal (P : M3) : Prop :=
  a11 P * a11 P + a21 P * a21 P + a31 P * a31 P = 1 /\
  a12 P * a12 P + a22 P * a22 P + a32 P * a32 P = 1 /\
  a13 P * a13 P + a23 P * a23 P + a33 P * a33 P = 1 /\
  a11 P * a12 P + a21 P * a22 P + a31 P * a32 P = 0 /\
  a11 P * a13 P + a21 P * a23 P + a31 P * a33 P = 0 /\
  a12 P * a13 P + a22 P * a23 P + a32 P * a33 P = 0.

Lemma mv_isometry (P : M3) (v : V3) : orthogonal P -> vnorm (mv P v) = vnorm v.
Proof.
  intros (H1 & H2 & H3 & H4 & H5 & H6). unfold vnorm. f_equal.
  destruct P as [p11 p12 p13 p21 p22 p23 p31 p32 p33], v as [x y z]. simpl in *.
  transitivity (x * x * (p11 * p11 + p21 * p21 + p31 * p31) + y * y * (p12 * p12 + p22 * p22 + p32 * p32)
                + z * z * (p13 * p13 + p23 * p23 + p33 * p33)
                + 2 * x * y * (p11 * p12 + p21 * p22 + p31 * p32)
                + 2 * x * z * (p11 * p13 + p21 * p23 + p31 * p33)
                + 2 * y * z * (p12 * p13 + p22 * p23 + p32 * p33)); [ring|].
  rewrite H1, H2, H3, H4, H5, H6. ring.
Qed.

Lemma mv_sub (P : M3) (a b : V3) : vsub (mv P a) (mv P b) = mv P (vsub a b).
Proof. destruct P, a, b. unfold mv, vsub; simpl. f_equal; ring. Qed.

(** The joint's rotation about z by theta. *)
Definition rotz (th : R) (v : V3) : V3 :=
  mkV3 (cos th * vx v - sin th * vy v) (sin th * vx v + cos th * vy v) (vz v).

Lemma rotz_isometry (th : R) (v : V3) : vnorm (rotz th v) = vnorm v.
Proof.
  unfold vnorm, rotz; simpl. f_equal. pose proof (sin2_cos2 th) as E. unfold Rsqr in E.
  transitivity ((sin th * sin th + cos th * cos th) * (vx v * vx v + vy v * vy v) + vz v * vz v); [ring|].
  rewrite E. ring.
Qed.

Lemma rotz_sub (th : R) (a b : V3) : vsub (rotz th a) (rotz th b) = rotz th (vsub a b).
Proof. destruct a, b. unfold rotz, vsub; simpl. f_equal; ring. Qed.

(** |sin x| <= |x|. *)
Lemma abs_sin_le (x : R) : Rabs (sin x) <= Rabs x.
Proof.
  assert (Hpos : forall y, 0 <= y -> Rabs (sin y) <= y).
  { intros y Hy. destruct (Req_dec y 0) as [->|Hy0]; [rewrite sin_0, Rabs_R0; lra|].
    pose proof (sin_lt_x y ltac:(lra)). pose proof (SIN_bound y) as [Hm _].
    apply abs_le. split; [|lra].
    destruct (Rle_dec 1 y); [lra|]. assert (0 <= sin y) by (apply sin_ge_0; pose proof PI2_1; lra). lra. }
  destruct (Rle_dec 0 x) as [Hx|Hx].
  - rewrite (Rabs_right x) by lra. apply Hpos. exact Hx.
  - rewrite (Rabs_left x) by lra. pose proof (Hpos (- x) ltac:(lra)) as H.
    rewrite sin_neg, Rabs_Ropp in H. exact H.
Qed.

(** Two rotations of the same vector differ by at most |a - b| |v| (the chord of the arc). *)
Lemma rotz_lipschitz (a b : R) (v : V3) : vnorm (vsub (rotz a v) (rotz b v)) <= Rabs (a - b) * vnorm v.
Proof.
  pose proof (vnorm_nonneg v). pose proof (Rabs_pos (a - b)).
  apply vnorm_le; [apply Rmult_le_pos; assumption|].
  replace (Rabs (a - b) * vnorm v * (Rabs (a - b) * vnorm v)) with
    ((Rabs (a - b) * Rabs (a - b)) * (vnorm v * vnorm v)) by ring.
  rewrite vnorm_sq.
  replace (Rabs (a - b) * Rabs (a - b)) with ((a - b) * (a - b))
    by (let Q := fresh in pose proof (Rsqr_abs (a - b)) as Q; unfold Rsqr in Q; lra).
  (* |rotz a v - rotz b v|^2 = (x^2 + y^2) (2 - 2 cos (a - b)) = (x^2 + y^2) 4 sin^2 ((a - b)/2) *)
  set (h := (a - b) / 2).
  assert (Hc : cos (a - b) = 1 - 2 * sin h * sin h)
    by (unfold h; rewrite <- cos_2a_sin; f_equal; field).
  assert (Hs : sin h * sin h <= h * h).
  { pose proof (abs_sin_le h) as S. pose proof (Rabs_pos (sin h)).
    pose proof (Rsqr_abs (sin h)) as Q1. pose proof (Rsqr_abs h) as Q2. unfold Rsqr in Q1, Q2.
    rewrite Q1, Q2. apply Rmult_le_compat; assumption. }
  assert (E : nsq (vsub (rotz a v) (rotz b v))
              = (vx v * vx v + vy v * vy v) * (2 - 2 * cos (a - b))).
  { unfold nsq, vsub, rotz; simpl. rewrite cos_minus.
    pose proof (sin2_cos2 a) as Ea. pose proof (sin2_cos2 b) as Eb. unfold Rsqr in Ea, Eb.
    transitivity ((vx v * vx v + vy v * vy v) * ((sin a * sin a + cos a * cos a) + (sin b * sin b + cos b * cos b)
                  - 2 * (cos a * cos b + sin a * sin b))); [ring|].
    rewrite Ea, Eb. ring. }
  rewrite E, Hc. unfold nsq.
  assert (Hab : (a - b) * (a - b) = 4 * (h * h)) by (unfold h; field).
  rewrite Hab. nra.
Qed.

(** e_z x v, the rate of change of rotz: d/dth rotz th v = rotz th (perp v). *)
Definition perp (v : V3) : V3 := mkV3 (- vy v) (vx v) 0.

Lemma perp_norm (v : V3) : vnorm (perp v) <= vnorm v.
Proof. unfold vnorm, perp; simpl. apply sqrt_le_1_alt. nra. Qed.

Lemma perp_sub (a b : V3) : vsub (perp a) (perp b) = perp (vsub a b).
Proof. destruct a, b. unfold perp, vsub; simpl. f_equal; ring. Qed.

(** ** The chain *)

(** A joint: its placement in the previous joint's frame (rotation, translation). *)
Record Link := mkLink { lrot : M3; ltr : V3 }.

(** The chain's length beyond each joint: |t_1| + ... + |t_n| + |t_f|. *)
Fixpoint reach (L : list Link) (tf : V3) : R :=
  match L with [] => vnorm tf | l :: ls => vnorm (ltr l) + reach ls tf end.

(** The point at q + tau Delta (js: the pairs (q_i, Delta_i)). *)
Fixpoint ppos (L : list Link) (tf : V3) (js : list (R * R)) (t : R) : V3 :=
  match L, js with
  | l :: ls, (qi, di) :: js' => vadd (ltr l) (mv (lrot l) (rotz (qi + t * di) (ppos ls tf js' t)))
  | _, _ => tf
  end.

(** w_i |Delta_i| summed: the path bound D ([reach_weights] w_i = the reach beyond joint i). *)
Fixpoint speed (L : list Link) (tf : V3) (js : list (R * R)) : R :=
  match L, js with
  | l :: ls, (_, di) :: js' => reach ls tf * Rabs di + speed ls tf js'
  | _, _ => 0
  end.

(** The weights w_i themselves (one per joint of the chain). *)
Fixpoint weights (L : list Link) (tf : V3) : list R :=
  match L with [] => [] | l :: ls => reach ls tf :: weights ls tf end.

Definition all_orthogonal (L : list Link) : Prop := Forall (fun l => orthogonal (lrot l)) L.

Lemma reach_nonneg (L : list Link) (tf : V3) : 0 <= reach L tf.
Proof. induction L; simpl; [apply vnorm_nonneg|]. pose proof (vnorm_nonneg (ltr a)). lra. Qed.

Lemma speed_nonneg (L : list Link) (tf : V3) (js : list (R * R)) : 0 <= speed L tf js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[qi di] js]; simpl; try lra.
  pose proof (reach_nonneg ls tf). pose proof (Rabs_pos di). specialize (IH js). nra.
Qed.

Lemma tf_le_reach (L : list Link) (tf : V3) : vnorm tf <= reach L tf.
Proof. induction L; simpl; [lra|]. pose proof (vnorm_nonneg (ltr a)). lra. Qed.

Theorem chain_reach (L : list Link) (tf : V3) (js : list (R * R)) (t : R) :
  all_orthogonal L -> vnorm (ppos L tf js t) <= reach L tf.
Proof.
  revert js. induction L as [|l ls IH]; intros js HL.
  - destruct js; simpl; lra.
  - inversion HL as [|? ? Hl Hls]; subst. destruct js as [|[qi di] js]; simpl.
    + pose proof (tf_le_reach (l :: ls) tf). simpl in *. lra.
    + eapply Rle_trans; [apply vnorm_triangle|].
      rewrite mv_isometry, rotz_isometry by exact Hl. specialize (IH js Hls). lra.
Qed.

(** The path bound: |p(s) - p(t)| <= D |s - t|, D = sum_i w_i |Delta_i| (Euclidean norm). *)
Theorem chain_lipschitz (L : list Link) (tf : V3) (js : list (R * R)) (s t : R) :
  all_orthogonal L ->
  vnorm (vsub (ppos L tf js s) (ppos L tf js t)) <= speed L tf js * Rabs (s - t).
Proof.
  revert js. induction L as [|l ls IH]; intros js HL.
  - destruct js; simpl; unfold vsub; simpl; rewrite !Rminus_eq_0, Rmult_0_l; fold vzero; rewrite vnorm_zero; lra.
  - inversion HL as [|? ? Hl Hls]; subst. destruct js as [|[qi di] js]; simpl.
    + unfold vsub; simpl. rewrite !Rminus_eq_0, Rmult_0_l. fold vzero. rewrite vnorm_zero. lra.
    + rewrite vsub_add, mv_sub, mv_isometry by exact Hl.
      set (gs := ppos ls tf js s). set (gt := ppos ls tf js t).
      rewrite (vsub_split _ _ (rotz (qi + s * di) gt)).
      eapply Rle_trans; [apply vnorm_triangle|].
      rewrite rotz_sub, rotz_isometry.
      pose proof (IH js Hls) as Hg. fold gs gt in Hg.
      pose proof (rotz_lipschitz (qi + s * di) (qi + t * di) gt) as Hr.
      replace (qi + s * di - (qi + t * di)) with (di * (s - t)) in Hr by ring.
      rewrite Rabs_mult in Hr.
      pose proof (chain_reach ls tf js t Hls) as Hgt. fold gt in Hgt.
      pose proof (Rabs_pos di). pose proof (Rabs_pos (s - t)).
      assert (Rabs di * Rabs (s - t) * vnorm gt <= Rabs di * Rabs (s - t) * reach ls tf)
        by (apply Rmult_le_compat_l; [nra|exact Hgt]).
      nra.
Qed.

(** ** Discharging Sampling.v's [path_lipschitz]: the paired rule with D from the geometry *)

Lemma ninf_vsub_le (a b : V3) : ninf (vsub a b) <= vnorm (vsub a b).
Proof. apply ninf_le_vnorm. Qed.

(** The code's nonlinear check (qpsafe.qpmode.QPMode._clear), keep-out box b, radius r: the
    clearance f tau = clear_out b (p(q + tau Delta)) - r along the tick, Delta = qdot dt, and
    D = sum_i w_i |Delta_i| = dt sum_i w_i |qdot_i| (exact reals).  Every piece's two end samples
    adding up to D/N makes the whole path clear — no hypothesis on the path left. *)
Theorem reach_paired_clear (L : list Link) (tf : V3) (js : list (R * R)) (b : Box) (r : R) (N : nat) :
  all_orthogonal L -> (0 < N)%nat ->
  (forall j, (j < N)%nat ->
     speed L tf js / INR N <= (clear_out b (ppos L tf js (INR j / INR N)) - r)
                              + (clear_out b (ppos L tf js (INR (S j) / INR N)) - r)) ->
  forall t, 0 <= t <= 1 -> r <= clear_out b (ppos L tf js t).
Proof.
  intros HL HN Hp t Ht.
  enough (0 <= clear_out b (ppos L tf js t) - r) by lra.
  apply (paired_samples_clear (fun t => clear_out b (ppos L tf js t) - r) (speed L tf js) N
           HN); [|exact Hp|exact Ht].
  intros s u Hs Hu.
  destruct (path_clearance_lipschitz b (ppos L tf js) (speed L tf js) r
              (fun s u _ _ => Rle_trans _ _ _ (ninf_vsub_le _ _) (chain_lipschitz L tf js s u HL)) s u Hs Hu).
  assumption.
Qed.

(** The same for the workspace box (keep-in: the min over its faces). *)
Theorem reach_paired_clear_in (L : list Link) (tf : V3) (js : list (R * R)) (b : Box) (r : R) (N : nat) :
  all_orthogonal L -> (0 < N)%nat ->
  (forall j, (j < N)%nat ->
     speed L tf js / INR N <= (clear_in b (ppos L tf js (INR j / INR N)) - r)
                              + (clear_in b (ppos L tf js (INR (S j) / INR N)) - r)) ->
  forall t, 0 <= t <= 1 -> r <= clear_in b (ppos L tf js t).
Proof.
  intros HL HN Hp t Ht.
  enough (0 <= clear_in b (ppos L tf js t) - r) by lra.
  apply (paired_samples_clear (fun t => clear_in b (ppos L tf js t) - r) (speed L tf js) N
           HN); [|exact Hp|exact Ht].
  intros s u Hs Hu.
  destruct (path_clearance_lipschitz b (ppos L tf js) (speed L tf js) r
              (fun s u _ _ => Rle_trans _ _ _ (ninf_vsub_le _ _) (chain_lipschitz L tf js s u HL)) s u Hs Hu).
  assumption.
Qed.
