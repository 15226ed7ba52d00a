(** * Capsules against keep-out boxes: the row, the path bound, the witness switching argument.

    qpsafe/barriers/capsule.py, qpsafe/barriers/segment_box.py.  A capsule is the set of points
    within r of the segment [a, c] (both ends on the arm); against an axis-aligned box its
    distance is sigma = min over t in [0, 1] of the box distance of lerp a c t ([seg_min]: what
    [segment_box] returns, D with its minimiser t_star), and its clearance is sigma - r.

    - The box's Euclidean distance is the distance to the clamp [proj] ([box_dist_proj]), which is
      in the box and makes an obtuse angle with every point of it ([proj_obtuse]); so the box
      distance is 1-Lipschitz ([box_dist_lipschitz]), and every plane with |n| <= 1 and
      n.y <= h on the box bounds it from below: n.x - h <= box_dist x ([plane_lower_bound]).
    - The code's normal at an outside witness w, n = (w - proj w)/|w - proj w| with
      h = n.(proj w), is such a plane and realises the distance there ([witness_plane]).
    - Path check: sigma is 1-Lipschitz in the ends jointly, |sigma - sigma'| <=
      max(|a - a'|, |c - c'|) ([seg_min_lipschitz]); along a tick with both ends moving along the
      chain of Reach.v, sigma is D-Lipschitz for every D above both ends' path bounds
      ([capsule_path_lipschitz]), so the code's paired rule on sigma - r clears the whole tick
      ([capsule_paired_clear]), no path hypothesis left: the code's D uses per joint the max of
      every guarded frame's weights (capsule.py's reach: max(w(a), w(b))).
    - The row: g_i = -n.((1 - t) Ja_i + t Jb_i) ([capsule_g]) is a row of the one proven form; its
      exact approach is -n.(the point at t's linear motion) ([capsule_g_approach]).  Apart from the
      box the code's rows are its ends (t = 0 and t = 1) against the witness plane (Body.v
      [capsule_end_rows]) and a third row g = 0, d = FREE, which holds for every command exactly
      when it holds for the zero command ([free_row_any_command]).
    - The switching argument.  Whatever the next tick's witness, feature or face, this tick's
      plane bounds the next tick's distance: sigma' >= min(n.a' - h, n.c' - h)
      ([capsule_plane_bound]: the next segment is on the far side of this tick's plane, less its
      ends' dips) — what Body.v's [next] asks of a capsule, its two ends' rows on that plane
      bounding both terms.  The closed loop over the decision tree is Body.v's
      [body_closed_loop], one theorem for points and capsules. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From QPSafe Require Import Constants Monitor Invariance Errors Fallback Safety Sampling Budget Reach Loop.
Import ListNotations.
Open Scope R_scope.

(** ** The box: its clamp, its distance, its supporting planes *)

Definition box_ok (bx : Box) : Prop :=
  vx (lo bx) <= vx (hi bx) /\ vy (lo bx) <= vy (hi bx) /\ vz (lo bx) <= vz (hi bx).

(** segment_box's Π: np.minimum(np.maximum(w, lo), hi), per coordinate. *)
Definition clampc (l h x : R) : R := Rmin (Rmax x l) h.

Definition proj (bx : Box) (x : V3) : V3 :=
  mkV3 (clampc (vx (lo bx)) (vx (hi bx)) (vx x)) (clampc (vy (lo bx)) (vy (hi bx)) (vy x))
       (clampc (vz (lo bx)) (vz (hi bx)) (vz x)).

Lemma clampc_range (l h x : R) : l <= h -> l <= clampc l h x <= h.
Proof. intros H. unfold clampc, Rmin, Rmax. repeat destruct (Rle_dec _ _); lra. Qed.

Lemma excess_clamp (l h x : R) : l <= h -> excess l h x = Rabs (x - clampc l h x).
Proof.
  intros H. unfold excess, clampc, Rmin, Rmax.
  repeat destruct (Rle_dec _ _); unfold Rabs; destruct (Rcase_abs _); lra.
Qed.

Lemma clamp_obtuse (l h x y : R) : l <= h -> l <= y <= h -> (x - clampc l h x) * (y - clampc l h x) <= 0.
Proof. intros H Hy. unfold clampc, Rmin, Rmax. repeat destruct (Rle_dec _ _); nra. Qed.

Lemma proj_in_box (bx : Box) (x : V3) : box_ok bx -> in_box bx (proj bx x).
Proof.
  intros (Hx & Hy & Hz). unfold in_box, proj; simpl.
  split; [|split]; apply clampc_range; assumption.
Qed.

Lemma abs_sq (x : R) : Rabs x * Rabs x = x * x.
Proof. unfold Rabs. destruct (Rcase_abs x); ring. Qed.

Lemma box_dist_proj (bx : Box) (x : V3) : box_ok bx -> box_dist bx x = vnorm (vsub x (proj bx x)).
Proof.
  intros (Hx & Hy & Hz). unfold box_dist, vnorm, vsub, proj; simpl.
  rewrite (excess_clamp _ _ _ Hx), (excess_clamp _ _ _ Hy), (excess_clamp _ _ _ Hz), !abs_sq.
  reflexivity.
Qed.

Lemma proj_obtuse (bx : Box) (x y : V3) :
  box_ok bx -> in_box bx y -> dot (vsub x (proj bx x)) (vsub y (proj bx x)) <= 0.
Proof.
  intros (Hx & Hy & Hz) (Yx & Yy & Yz). unfold dot, vsub, proj; simpl.
  pose proof (clamp_obtuse _ _ (vx x) (vx y) Hx Yx). pose proof (clamp_obtuse _ _ (vy x) (vy y) Hy Yy).
  pose proof (clamp_obtuse _ _ (vz x) (vz y) Hz Yz). lra.
Qed.

Lemma box_dist_nonneg (bx : Box) (x : V3) : 0 <= box_dist bx x.
Proof. apply vnorm_nonneg. Qed.

Lemma vnorm_vsub_sym (a b : V3) : vnorm (vsub a b) = vnorm (vsub b a).
Proof. unfold vnorm, vsub; simpl. f_equal. ring. Qed.

(** The box distance is 1-Lipschitz (Euclidean). *)
Theorem box_dist_lipschitz (bx : Box) (x y : V3) :
  box_ok bx -> Rabs (box_dist bx x - box_dist bx y) <= vnorm (vsub x y).
Proof.
  intros Hb.
  assert (Hxy : forall x y, box_dist bx x <= vnorm (vsub x y) + box_dist bx y).
  { intros x0 y0. pose proof (box_dist_le bx x0 (proj bx y0) (proj_in_box bx y0 Hb)) as H.
    rewrite (box_dist_proj bx y0 Hb). rewrite (vsub_split x0 (proj bx y0) y0) in H.
    pose proof (vnorm_triangle (vsub x0 y0) (vsub y0 (proj bx y0))). lra. }
  pose proof (Hxy x y). pose proof (Hxy y x). rewrite vnorm_vsub_sym in H0.
  apply abs_le. split; lra.
Qed.

(** A supporting plane of the box: n.y <= h on it. *)
Definition plane_below (bx : Box) (n : V3) (h : R) : Prop := forall y, in_box bx y -> dot n y <= h.

Lemma dot_vsub (n a b : V3) : dot n a - dot n b = dot n (vsub a b).
Proof. unfold dot, vsub; simpl. ring. Qed.

Theorem plane_lower_bound (bx : Box) (n : V3) (h : R) (x : V3) :
  box_ok bx -> vnorm n <= 1 -> plane_below bx n h -> dot n x - h <= box_dist bx x.
Proof.
  intros Hb Hn Hp.
  pose proof (Hp (proj bx x) (proj_in_box bx x Hb)) as Hy.
  rewrite (box_dist_proj bx x Hb).
  pose proof (dot_vsub n x (proj bx x)) as E.
  pose proof (cauchy_schwarz n (vsub x (proj bx x))) as C. apply abs_le_inv in C.
  pose proof (vnorm_nonneg (vsub x (proj bx x))). pose proof (vnorm_nonneg n).
  assert (vnorm n * vnorm (vsub x (proj bx x)) <= vnorm (vsub x (proj bx x))) by nra.
  lra.
Qed.

(** The code's normal at a witness outside the box (segment_box: n = cw / D, cw = w - Π(w)). *)
Definition wnormal (bx : Box) (w : V3) : V3 := vscale (/ box_dist bx w) (vsub w (proj bx w)).
Definition wplane (bx : Box) (w : V3) : R := dot (wnormal bx w) (proj bx w).

Theorem witness_plane (bx : Box) (w : V3) : box_ok bx -> 0 < box_dist bx w ->
  vnorm (wnormal bx w) = 1 /\ plane_below bx (wnormal bx w) (wplane bx w) /\
  dot (wnormal bx w) w - wplane bx w = box_dist bx w.
Proof.
  intros Hb Hd. pose proof (box_dist_proj bx w Hb) as E.
  assert (Hi : 0 < / box_dist bx w) by (apply Rinv_0_lt_compat; lra).
  unfold wplane, wnormal. split; [|split].
  - rewrite vnorm_scale, Rabs_right by lra. rewrite <- E. field. lra.
  - intros y Hy. pose proof (proj_obtuse bx w y Hb Hy) as O.
    assert (dot (vscale (/ box_dist bx w) (vsub w (proj bx w))) y
            - dot (vscale (/ box_dist bx w) (vsub w (proj bx w))) (proj bx w)
            = / box_dist bx w * dot (vsub w (proj bx w)) (vsub y (proj bx w)))
      by (unfold dot, vscale, vsub; simpl; ring).
    nra.
  - assert (dot (vscale (/ box_dist bx w) (vsub w (proj bx w))) w
            - dot (vscale (/ box_dist bx w) (vsub w (proj bx w))) (proj bx w)
            = / box_dist bx w * nsq (vsub w (proj bx w)))
      by (unfold dot, nsq, vscale, vsub; simpl; ring).
    rewrite H, <- vnorm_sq, <- E. field. lra.
Qed.

(** ** The segment's distance: a minimum over the segment, attained *)

Definition seg_min (bx : Box) (a c : V3) (s : R) : Prop :=
  (forall t, 0 <= t <= 1 -> s <= box_dist bx (lerp a c t)) /\
  (exists t, 0 <= t <= 1 /\ s = box_dist bx (lerp a c t)).

Lemma lerp_move (a c a' c' : V3) (t : R) : 0 <= t <= 1 ->
  vnorm (vsub (lerp a c t) (lerp a' c' t)) <= Rmax (vnorm (vsub a a')) (vnorm (vsub c c')).
Proof.
  intros Ht.
  replace (vsub (lerp a c t) (lerp a' c' t)) with (vadd (vscale (1 - t) (vsub a a')) (vscale t (vsub c c')))
    by (destruct a, c, a', c'; unfold lerp, vsub, vadd, vscale; simpl; f_equal; ring).
  eapply Rle_trans; [apply vnorm_triangle|]. rewrite !vnorm_scale, (Rabs_right (1 - t)), (Rabs_right t) by lra.
  pose proof (Rmax_l (vnorm (vsub a a')) (vnorm (vsub c c'))).
  pose proof (Rmax_r (vnorm (vsub a a')) (vnorm (vsub c c'))). nra.
Qed.

(** The capsule's distance is 1-Lipschitz in its two ends jointly. *)
Theorem seg_min_lipschitz (bx : Box) (a c a' c' : V3) (s s' : R) :
  box_ok bx -> seg_min bx a c s -> seg_min bx a' c' s' ->
  Rabs (s - s') <= Rmax (vnorm (vsub a a')) (vnorm (vsub c c')).
Proof.
  intros Hb [H1 (t & Ht & E)] [H1' (t' & Ht' & E')].
  pose proof (H1 t' Ht').
  pose proof (box_dist_lipschitz bx (lerp a c t') (lerp a' c' t') Hb) as L1. apply abs_le_inv in L1.
  pose proof (lerp_move a c a' c' t' Ht').
  pose proof (H1' t Ht).
  pose proof (box_dist_lipschitz bx (lerp a c t) (lerp a' c' t) Hb) as L2. apply abs_le_inv in L2.
  pose proof (lerp_move a c a' c' t Ht).
  apply abs_le. split; lra.
Qed.

(** ** The path check: the capsule's clearance along a tick *)

(** Both ends move along Reach.v's chain (js: the tick's joint segment q + tau Delta); D above
    both ends' path bounds (the code: dt sum_i w_i |qdot_i|, w_i the max of every guarded frame's
    weight, so of both ends').  Then sigma along the tick is D-Lipschitz. *)
Theorem capsule_path_lipschitz (bx : Box) (La Lc : list Link) (tfa tfc : V3) (js : list (R * R))
    (sig : R -> R) (D : R) :
  box_ok bx -> all_orthogonal La -> all_orthogonal Lc ->
  speed La tfa js <= D -> speed Lc tfc js <= D ->
  (forall tau, 0 <= tau <= 1 -> seg_min bx (ppos La tfa js tau) (ppos Lc tfc js tau) (sig tau)) ->
  forall s t, 0 <= s <= 1 -> 0 <= t <= 1 -> Rabs (sig s - sig t) <= D * Rabs (s - t).
Proof.
  intros Hb HLa HLc Ha Hc Hs s t Hs1 Ht1.
  eapply Rle_trans; [exact (seg_min_lipschitz bx _ _ _ _ _ _ Hb (Hs s Hs1) (Hs t Ht1))|].
  pose proof (chain_lipschitz La tfa js s t HLa). pose proof (chain_lipschitz Lc tfc js s t HLc).
  pose proof (Rabs_pos (s - t)).
  apply Rmax_lub; nra.
Qed.

(** The code's paired rule (QPMode._clear) on the capsule's clearance sigma - r, with that D:
    the whole tick is clear, and every point within r of the segment is outside the box. *)
Theorem capsule_paired_clear (bx : Box) (La Lc : list Link) (tfa tfc : V3) (js : list (R * R))
    (sig : R -> R) (D r : R) (N : nat) :
  box_ok bx -> all_orthogonal La -> all_orthogonal Lc ->
  speed La tfa js <= D -> speed Lc tfc js <= D -> (0 < N)%nat ->
  (forall tau, 0 <= tau <= 1 -> seg_min bx (ppos La tfa js tau) (ppos Lc tfc js tau) (sig tau)) ->
  (forall j, (j < N)%nat -> D / INR N <= (sig (INR j / INR N) - r) + (sig (INR (S j) / INR N) - r)) ->
  forall tau, 0 <= tau <= 1 ->
    r <= sig tau /\
    (forall t y, 0 <= t <= 1 ->
       vnorm (vsub (lerp (ppos La tfa js tau) (ppos Lc tfc js tau) t) y) < r -> ~ in_box bx y).
Proof.
  intros Hb HLa HLc Ha Hc HN Hs Hp tau Htau.
  assert (Hr : r <= sig tau).
  { enough (0 <= sig tau - r) by lra.
    apply (paired_samples_clear (fun t => sig t - r) D N HN); [|exact Hp|exact Htau].
    intros s t Hs1 Ht1. replace (sig s - r - (sig t - r)) with (sig s - sig t) by ring.
    exact (capsule_path_lipschitz bx La Lc tfa tfc js sig D Hb HLa HLc Ha Hc Hs s t Hs1 Ht1). }
  split; [exact Hr|].
  apply (capsule_outside_box bx _ _ (sig tau) r Hr). apply (Hs tau Htau).
Qed.

(** ** The capsule row is a row

    capsule.py: g = -n.J_w, J_w = (1 - t) J_a + t J_b (the witness point's Jacobian, exact for a
    point fixed to the link), one entry per joint; a list of joint columns J_i (V3) per end. *)

Fixpoint jv (J : list V3) (q : list R) : V3 :=
  match J, q with
  | j :: J', qi :: q' => vadd (vscale qi j) (jv J' q')
  | _, _ => vzero
  end.

Definition capsule_g (n : V3) (t : R) (Ja Jb : list V3) : list R :=
  map (fun p => - dot n (lerp (fst p) (snd p) t)) (combine Ja Jb).

Lemma dot_ex_acc (s : R) (l : list (R * R)) : dot_ex s l = s + dot_ex 0 l.
Proof.
  revert s. induction l as [|[x y] l IH]; intros s; simpl; [ring|].
  rewrite (IH (s + x * y)), (IH (0 + x * y)). ring.
Qed.

(** Its exact sum is minus the normal component of the witness point's linear velocity: the row
    is the witness point's row, of the one proven form (Monitor.v, Loop.v apply unchanged). *)
Theorem capsule_g_approach (n : V3) (t : R) (Ja Jb : list V3) (q : list R) :
  length Ja = length Jb ->
  dot_ex 0 (combine (capsule_g n t Ja Jb) q) = - dot n (lerp (jv Ja q) (jv Jb q) t).
Proof.
  revert Jb q. induction Ja as [|ja Ja IH]; intros [|jb Jb] q Hl; simpl in Hl; try discriminate.
  - destruct q; simpl; unfold dot, lerp, vzero, vadd, vscale; simpl; ring.
  - destruct q as [|qi q].
    + simpl. unfold dot, lerp, vzero, vadd, vscale; simpl; ring.
    + unfold capsule_g. simpl. rewrite dot_ex_acc. fold (capsule_g n t Ja Jb).
      rewrite (IH Jb q ltac:(lia)).
      unfold dot, lerp, vadd, vscale; simpl. ring.
Qed.

(** The code's third row of a pair (g = 0, d = FREE: apart from the box always, inside it when the
    witness is an end): such a row holds for every command exactly when it holds for the zero
    command (the monitor checks q̇ = 0 on every row of a safe state). *)
Lemma dot_fl_zeros_l (choice : Z -> bool) (q : list R) (n : nat) :
  dot_fl choice 0 (combine (zeros n) q) = 0.
Proof.
  revert q. induction n as [|n IH]; intros [|qi q]; simpl; try reflexivity.
  rewrite Rmult_0_l, (rnd_0 choice), Rplus_0_r, (rnd_0 choice). apply IH.
Qed.

Theorem free_row_any_command (choice : Z -> bool) (n : nat) (q : list R) (dt d m gamma eps : R) :
  zero_ok choice gamma eps (mkFRow (zeros n) d m) <-> row_accepts choice (zeros n) q dt d m gamma eps.
Proof.
  unfold zero_ok, row_accepts, lhs_fl. simpl. rewrite dot_fl_zeros_l, Rmult_0_l, (rnd_0 choice). tauto.
Qed.

(** ** The switching argument: this tick's plane bounds the next tick's distance *)

Lemma lerp_dot (n a c : V3) (t : R) : dot n (lerp a c t) = dot n a + t * dot n (vsub c a).
Proof. unfold dot, lerp, vadd, vscale, vsub; simpl. ring. Qed.

Lemma lerp_0 (a c : V3) : lerp a c 0 = a.
Proof. destruct a, c. unfold lerp, vadd, vscale; simpl. f_equal; ring. Qed.

Lemma lerp_1 (a c : V3) : lerp a c 1 = c.
Proof. destruct a, c. unfold lerp, vadd, vscale; simpl. f_equal; ring. Qed.

(** Whatever segment [a', c'] the next tick brings, whatever its witness, closest feature or face:
    its distance is at least the smaller of its ends' distances past any supporting plane. *)
Theorem capsule_plane_bound (bx : Box) (n : V3) (h : R) (a c : V3) (s : R) :
  box_ok bx -> vnorm n <= 1 -> plane_below bx n h -> seg_min bx a c s ->
  Rmin (dot n a - h) (dot n c - h) <= s.
Proof.
  intros Hb Hn Hp [_ (t & Ht & E)]. rewrite E.
  eapply Rle_trans; [|apply (plane_lower_bound bx n h _ Hb Hn Hp)].
  rewrite lerp_dot, <- dot_vsub.
  unfold Rmin. destruct (Rle_dec _ _); nra.
Qed.
