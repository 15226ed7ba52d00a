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
      exact approach is -n.(the witness point's linear motion) ([capsule_g_approach]); the row
      the code writes when the witness is an end (g = 0, d = FREE) holds for every command
      exactly when it holds for the zero command ([free_row_any_command]).
    - The switching argument.  Whatever the next tick's witness, feature or face, this tick's
      plane bounds the next tick's distance: sigma' >= min(n.a' - h, n.c' - h)
      ([capsule_plane_bound]: the next segment is on the far side of this tick's plane, less its
      ends' dips).  The witness row bounds the plane distance of the witness point only, so the
      ends can dip below it by the segment's turn toward the plane,
      max(t, 1 - t) |n.(u' - u)|, u = c - a ([witness_rotation_bound]; plus rho, the witness's
      first-order optimality slack, 0 at an exact minimiser).  Beside one face (both ends' own
      planes are the witness plane) the two end rows are exact and no turn term arises
      ([beside_a_face_step]).
    - [capsule_closed_loop], [capsule_never_crosses]: the decision tree of Loop.v for the pair's
      carrying row (the witness row, or an end row when the witness is that end), named errors,
      the turn bound S and the budget E_e + S + gamma Z <= gamma margin: the capsule's clearance
      sigma_k - r >= min(sigma_0 - r, margin - (E_e + S + gamma Z)/gamma) - W_k (E_e + S);
      [segment_turn], [turn_from_geometry]: with both ends on one link the turn bound is
      S = |u| sum_i |Delta_i| + rho, from the chain of Reach.v. *)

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

(** When the witness is an end, the code writes g = 0, d = FREE (the end row carries the pair):
    such a row holds for every command exactly when it holds for the zero command (the monitor
    checks q̇ = 0 on every row of a safe state). *)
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

(** The ends of the next segment dip below its point at this tick's witness parameter t by at
    most the segment's turn toward the plane, max(t, 1 - t) |n.(u' - u)|, u = c - a, plus rho, the
    witness's first-order optimality slack ((s - t) n.u >= -rho for every s: rho = 0 when t
    minimises n along the segment, as the exact witness does). *)
Theorem witness_rotation_bound (n a c a' c' : V3) (t rho : R) :
  0 <= t <= 1 ->
  (forall s, 0 <= s <= 1 -> - rho <= (s - t) * dot n (vsub c a)) ->
  dot n (lerp a' c' t) - Rmax t (1 - t) * Rabs (dot n (vsub (vsub c' a') (vsub c a))) - rho
    <= Rmin (dot n a') (dot n c').
Proof.
  intros Ht Hopt.
  pose proof (Hopt 0 ltac:(lra)) as H0. pose proof (Hopt 1 ltac:(lra)) as H1.
  set (U := dot n (vsub c a)) in *.
  set (X := dot n (vsub (vsub c' a') (vsub c a))).
  assert (EU : dot n (vsub c' a') = U + X)
    by (unfold U, X, dot, vsub; simpl; ring).
  pose proof (lerp_dot n a' c' t) as L. rewrite EU in L.
  pose proof (Rmax_l t (1 - t)). pose proof (Rmax_r t (1 - t)).
  pose proof (Rle_abs X). pose proof (Rabs_pos X).
  assert (-X <= Rabs X) by (rewrite <- Rabs_Ropp; apply Rle_abs).
  set (M := Rmax t (1 - t)) in *.
  assert (t * X <= M * Rabs X) by (apply Rle_trans with (t * Rabs X); [apply Rmult_le_compat_l | apply Rmult_le_compat_r]; lra).
  assert ((1 - t) * - X <= M * Rabs X) by (apply Rle_trans with ((1 - t) * Rabs X); [apply Rmult_le_compat_l | apply Rmult_le_compat_r]; lra).
  assert (L2 : dot n (lerp a' c' t) = dot n a' + t * U + t * X) by (rewrite L; ring).
  assert (Ec : dot n c' = dot n a' + U + X) by (rewrite <- dot_vsub in EU; lra).
  assert (H0' : - rho <= - (t * U)) by (replace (- (t * U)) with ((0 - t) * U) by ring; exact H0).
  assert (H1' : - rho <= U - t * U) by (replace (U - t * U) with ((1 - t) * U) by ring; exact H1).
  assert (Hx : (1 - t) * - X = t * X - X) by ring.
  apply Rmin_glb; lra.
Qed.

(** Beside one face: when both ends' own planes are the witness plane (n, h) — each end row's
    normal is n and its d is its plane distance — the two end rows bound the next distance with
    no turn term: sigma' - m >= (1 - gamma)(sigma - m) - E, as for a point. *)
Theorem beside_a_face_step (bx : Box) (n : V3) (h gamma m E : R) (a c a' c' va vc : V3) (s s' : R) :
  box_ok bx -> vnorm n <= 1 -> plane_below bx n h -> 0 <= gamma <= 1 ->
  seg_min bx a c s -> seg_min bx a' c' s' ->
  box_dist bx a = dot n a - h -> box_dist bx c = dot n c - h ->
  Rabs (dot n (vsub a' (vadd a va))) <= E -> Rabs (dot n (vsub c' (vadd c vc))) <= E ->
  - dot n va <= gamma * (box_dist bx a - m) -> - dot n vc <= gamma * (box_dist bx c - m) ->
  (1 - gamma) * s + gamma * m - E <= s'.
Proof.
  intros Hb Hn Hp Hg Hs Hs' Ea Ec Ha Hc Ra Rc.
  pose proof (capsule_plane_bound bx n h a' c' s' Hb Hn Hp Hs') as P.
  destruct Hs as [Hall _].
  pose proof (Hall 0 ltac:(lra)) as S0. pose proof (Hall 1 ltac:(lra)) as S1.
  rewrite lerp_0 in S0. rewrite lerp_1 in S1.
  apply abs_le_inv in Ha, Hc.
  assert (Da : dot n (vsub a' (vadd a va)) = dot n a' - dot n a - dot n va)
    by (unfold dot, vsub, vadd; simpl; ring).
  assert (Dc : dot n (vsub c' (vadd c vc)) = dot n c' - dot n c - dot n vc)
    by (unfold dot, vsub, vadd; simpl; ring).
  assert (dot n a' - h >= (1 - gamma) * s + gamma * m - E) by nra.
  assert (dot n c' - h >= (1 - gamma) * s + gamma * m - E) by nra.
  unfold Rmin in P. destruct (Rle_dec _ _); lra.
Qed.

(** ** The capsule in closed loop, over QP mode's decision tree (Loop.v)

    One (capsule, box) pair; its carrying row each tick: the witness row (capsule_g at the
    witness parameter t and normal n), or the end row when the witness is that end (t = 0 or 1,
    the end's own normal; the witness row is then the FREE row, [free_row_any_command]).  The
    branch analysis is Loop.v's ([proven_branch_row], [weak_branch_row]) with g = capsule_g. *)
Section CapsuleLoop.

Variable choice : Z -> bool.
Variables gamma margin r : R.
Local Notation m := (margin + r).
Variable bx : Box.
(** Tick k: both ends' Jacobian columns, the command, the pair's perceived distance, the
    monitor's d, dt and the rows' dt; the branch; the fallback's data (as in Loop.v). *)
Variables (Ja Jb : nat -> list V3) (qd : nat -> list R) (dhat dc dt dtr : nat -> R).
Variable br : nat -> Branch.
Variables (rows : nat -> list FRow) (xq cands : nat -> list R).
(** The true geometry: the ends, the witness plane (n, h) and parameter t, the optimality slack
    rho, the true segment distance sigma; the error bounds. *)
Variables (a c n : nat -> V3) (hp t rho sig : nat -> R) (Ee St Z : R).

Local Notation g := (fun k => capsule_g (n k) (t k) (Ja k) (Jb k)).

Hypothesis gamma_pos : 0 < gamma <= 1.
(** The code's control flow, as in Loop.v (qpmode.py), on the pair's carrying row: *)
Hypothesis dt_rule : forall k, 0 <= dt k <= dtr k.
Hypothesis recovery_dt : forall k, br k = BProven \/ br k = BWeak -> dtr k = dt k.
Hypothesis clamp : forall k, proven_b (br k) = true -> dc k <= dhat k.
Hypothesis tick : forall k, code_tick choice gamma m g qd dc dtr br rows xq cands k.
Hypothesis jac_len : forall k, length (Ja k) = length (Jb k).
(** The geometry (segment_box; [witness_plane] discharges [plane] and [witness] for the code's
    normal at an outside witness): *)
Hypothesis box_valid : box_ok bx.
Hypothesis sig_min : forall k, seg_min bx (a k) (c k) (sig k).
Hypothesis plane : forall k, vnorm (n k) <= 1 /\ plane_below bx (n k) (hp k).
Hypothesis witness : forall k, 0 <= t k <= 1 /\ sig k = dot (n k) (lerp (a k) (c k) (t k)) - hp k.
Hypothesis witness_opt : forall k s, 0 <= s <= 1 -> - rho k <= (s - t k) * dot (n k) (vsub (c k) (a k)).
(** Physical: the witness point's one-tick motion against its linear prediction dt J_w qdot, in
    the normal direction (linearisation, gradient and tracking errors together, as Ee in Loop.v). *)
Hypothesis motion_error : forall k,
  Rabs (dot (n k) (vsub (lerp (a (S k)) (c (S k)) (t k))
                        (vadd (lerp (a k) (c k) (t k))
                              (vscale (dt k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)))))) <= Ee.
(** The segment's turn toward the plane in one tick, with the slack: bounded by St. *)
Hypothesis turn : forall k,
  Rmax (t k) (1 - t k) * Rabs (dot (n k) (vsub (vsub (c (S k)) (a (S k))) (vsub (c k) (a k)))) + rho k <= St.
Hypothesis percept : forall k, Rabs (dhat k - sig k) <= Z.
(** The budget against the margin alone, with the turn: *)
Hypothesis budget : Ee + St + gamma * Z <= gamma * margin.

(** The carrying row's move away on tick k (the negated exact approach). *)
Definition capsule_away (k : nat) : R := - approach g qd dt k.

(** One tick with its own bound e on the witness point's motion error:
    sigma' >= sigma + away - e - S. *)
Lemma capsule_tick_at (k : nat) (e : R) :
  Rabs (dot (n k) (vsub (lerp (a (S k)) (c (S k)) (t k))
                        (vadd (lerp (a k) (c k) (t k))
                              (vscale (dt k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)))))) <= e ->
  sig k + capsule_away k - e - St <= sig (S k).
Proof.
  intros E. unfold capsule_away.
  destruct (plane k) as [Hn Hp]. destruct (witness k) as [Ht Hw].
  pose proof (capsule_plane_bound bx (n k) (hp k) (a (S k)) (c (S k)) (sig (S k)) box_valid Hn Hp (sig_min (S k))) as P.
  pose proof (witness_rotation_bound (n k) (a k) (c k) (a (S k)) (c (S k)) (t k) (rho k) Ht (witness_opt k)) as W.
  apply abs_le_inv in E.
  pose proof (turn k) as T.
  assert (Hap : approach g qd dt k = - dot (n k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)) * dt k).
  { unfold approach. rewrite capsule_g_approach by apply jac_len. reflexivity. }
  assert (Hsplit : dot (n k) (vsub (lerp (a (S k)) (c (S k)) (t k))
                        (vadd (lerp (a k) (c k) (t k))
                              (vscale (dt k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)))))
                   = dot (n k) (lerp (a (S k)) (c (S k)) (t k)) - dot (n k) (lerp (a k) (c k) (t k))
                     - dt k * dot (n k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)))
    by (unfold dot, vsub, vadd, vscale; simpl; ring).
  assert (Hmin : Rmin (dot (n k) (a (S k)) - hp k) (dot (n k) (c (S k)) - hp k)
                 = Rmin (dot (n k) (a (S k))) (dot (n k) (c (S k))) - hp k).
  { unfold Rmin. destruct (Rle_dec _ _), (Rle_dec _ _); lra. }
  lra.
Qed.

(** One tick: sigma' >= sigma - (the carrying row's exact approach) - Ee - S. *)
Lemma capsule_tick (k : nat) : sig k - approach g qd dt k - Ee - St <= sig (S k).
Proof. pose proof (capsule_tick_at k Ee (motion_error k)) as T. unfold capsule_away in T. lra. Qed.

Local Notation Es := (Ee + St).
Definition capsule_floor : R := margin - (Ee + St + gamma * Z) / gamma.

Lemma capsule_floor_nonneg : 0 <= capsule_floor.
Proof.
  unfold capsule_floor. assert ((Ee + St + gamma * Z) / gamma <= margin).
  { apply Rmult_le_reg_l with gamma; [lra|].
    replace (gamma * ((Ee + St + gamma * Z) / gamma)) with (Ee + St + gamma * Z) by (field; lra). lra. }
  lra.
Qed.

Lemma capsule_turn_nonneg : 0 <= St.
Proof.
  pose proof (turn O) as T. destruct (witness O) as [Ht _].
  pose proof (witness_opt O (t O) Ht) as R0. replace ((t O - t O) * dot (n O) (vsub (c O) (a O))) with 0 in R0 by ring.
  pose proof (Rmax_l (t O) (1 - t O)).
  pose proof (Rabs_pos (dot (n O) (vsub (vsub (c 1%nat) (a 1%nat)) (vsub (c O) (a O))))).
  assert (0 <= Rmax (t O) (1 - t O) * Rabs (dot (n O) (vsub (vsub (c 1%nat) (a 1%nat)) (vsub (c O) (a O)))))
    by (apply Rmult_le_pos; lra).
  lra.
Qed.

Lemma capsule_errors_nonneg : 0 <= Es.
Proof.
  pose proof (motion_error O) as E. pose proof capsule_turn_nonneg.
  pose proof (Rabs_pos (dot (n O) (vsub (lerp (a 1%nat) (c 1%nat) (t O))
                        (vadd (lerp (a O) (c O) (t O))
                              (vscale (dt O) (lerp (jv (Ja O) (qd O)) (jv (Jb O) (qd O)) (t O))))))).
  lra.
Qed.

(** ** The capsule in closed loop, with recovery's ask (as Progress.v's [switching_ask_decision_tree])

    Each tick's own bound ee k on the witness point's motion error (for the code's weak ticks:
    that tick's linearisation bound plus gradient and tracking errors, recovery's ask); the proven
    ticks keep [motion_error]'s uniform Ee and the budget.  The witness plane is re-chosen every
    tick (n k, hp k, t k: the capsule's own switching, carried by [capsule_plane_bound]).  A weak
    tick then loses only max(0, ee k + St - away k) ([capsule_ask_closed_loop]); when every weak
    tick moves away by at least ee k - A, at most W_k (A + St) in all ([capsule_ask_met]); with
    ee = Ee on every tick, at most W_k (Ee + St) ([capsule_closed_loop]). *)
Fixpoint capsule_ask_loss (ee : nat -> R) (k : nat) : R :=
  match k with
  | O => 0
  | S j => capsule_ask_loss ee j + (if proven_b (br j) then 0 else Rmax 0 (ee j + St - capsule_away j))
  end.

Lemma capsule_ask_loss_nonneg (ee : nat -> R) (k : nat) : 0 <= capsule_ask_loss ee k.
Proof.
  induction k as [|k IH]; simpl; [lra|]. destruct (proven_b (br k)); [lra|].
  assert (0 <= Rmax 0 (ee k + St - capsule_away k)) by apply Rmax_l. lra.
Qed.

Theorem capsule_ask_closed_loop (ee : nat -> R) :
  (forall k, Rabs (dot (n k) (vsub (lerp (a (S k)) (c (S k)) (t k))
                        (vadd (lerp (a k) (c k) (t k))
                              (vscale (dt k) (lerp (jv (Ja k) (qd k)) (jv (Jb k) (qd k)) (t k)))))) <= ee k) ->
  r <= sig O -> forall k,
  Rmin (sig O - r) capsule_floor - capsule_ask_loss ee k <= sig k - r.
Proof.
  intros Hee H0 k. pose proof capsule_floor_nonneg as HL.
  induction k as [|k IH].
  - simpl. pose proof (Rmin_l (sig O - r) capsule_floor). lra.
  - simpl. set (B := Rmin (sig O - r) capsule_floor - capsule_ask_loss ee k) in *.
    assert (HB : B <= capsule_floor).
    { unfold B. pose proof (Rmin_r (sig O - r) capsule_floor). pose proof (capsule_ask_loss_nonneg ee k). lra. }
    assert (HBdef : B = Rmin (sig O - r) capsule_floor - capsule_ask_loss ee k) by reflexivity.
    destruct (proven_b (br k)) eqn:Hb; cbv beta iota.
    + pose proof (capsule_tick k) as T.
      pose proof (proven_branch_row choice gamma margin r g qd dhat dc dt dtr br rows xq cands
                    gamma_pos dt_rule recovery_dt clamp tick k Hb) as Hrow.
      pose proof (percept k) as Hp. apply abs_le_inv in Hp.
      assert (Hg : gamma * (dhat k - sig k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
      assert (HLg : gamma * capsule_floor = gamma * margin - (Ee + St + gamma * Z))
        by (unfold capsule_floor; field; lra).
      assert (Step : sig (S k) - r - capsule_floor >= (1 - gamma) * (sig k - r - capsule_floor)) by nra.
      assert ((1 - gamma) * (sig k - r - capsule_floor) >= (1 - gamma) * (B - capsule_floor)) by nra.
      assert (0 <= gamma * (capsule_floor - B)) by (apply Rmult_le_pos; lra).
      assert ((1 - gamma) * (B - capsule_floor) >= B - capsule_floor) by nra.
      lra.
    + pose proof (capsule_tick_at k (ee k) (Hee k)) as T.
      pose proof (Rmax_r 0 (ee k + St - capsule_away k)). lra.
Qed.

Corollary capsule_ask_met (ee : nat -> R) (A : R) (k : nat) :
  0 <= A -> (forall j, (j < k)%nat -> proven_b (br j) = false -> ee j - capsule_away j <= A) ->
  capsule_ask_loss ee k <= weak_count br k * (A + St).
Proof.
  intros HA. pose proof capsule_turn_nonneg as HS.
  induction k as [|k IH]; intros Hmet; simpl; [lra|].
  assert (IH' : capsule_ask_loss ee k <= weak_count br k * (A + St))
    by (apply IH; intros j Hj; apply Hmet; lia).
  destruct (proven_b (br k)) eqn:Hb; [lra|].
  pose proof (Hmet k ltac:(lia) Hb) as Hk.
  assert (Rmax 0 (ee k + St - capsule_away k) <= A + St) by (apply Rmax_lub; lra).
  lra.
Qed.

(** The uniform Ee on every tick: a weak tick moves away (Loop.v [weak_branch_row]), so it loses
    at most Ee + St. *)
Theorem capsule_closed_loop : r <= sig O -> forall k,
  Rmin (sig O - r) capsule_floor - weak_count br k * Es <= sig k - r.
Proof.
  intros H0 k. pose proof (capsule_ask_closed_loop (fun _ => Ee) motion_error H0 k) as L.
  assert (capsule_ask_loss (fun _ => Ee) k <= weak_count br k * Es).
  { clear L. pose proof capsule_errors_nonneg as HE.
    induction k as [|k IH]; simpl; [lra|].
    destruct (proven_b (br k)) eqn:Hb; [lra|].
    pose proof (weak_branch_row choice gamma margin r g qd dc dt dtr br rows xq cands recovery_dt tick k Hb).
    assert (Rmax 0 (Ee + St - capsule_away k) <= Es) by (unfold capsule_away; apply Rmax_lub; lra).
    lra. }
  lra.
Qed.

(** No weak or stop tick for the pair: its clearance never falls below
    min(sigma_0 - r, margin - (Ee + St + gamma Z)/gamma) >= 0, and the capsule misses the box. *)
Corollary capsule_never_crosses :
  r <= sig O -> (forall k, proven_b (br k) = true) -> forall k,
  0 <= Rmin (sig O - r) capsule_floor /\ Rmin (sig O - r) capsule_floor <= sig k - r.
Proof.
  intros H0 Hall k. pose proof capsule_floor_nonneg as HL.
  split; [apply Rmin_glb; lra|].
  pose proof (capsule_closed_loop H0 k) as Hk.
  assert (Hw : weak_count br k = 0).
  { clear Hk. induction k as [|k IH]; simpl; [reflexivity|]. rewrite (Hall k). lra. }
  rewrite Hw in Hk. lra.
Qed.

End CapsuleLoop.

(** ** The segment's turn from the arm's geometry

    Both ends of a capsule on one link (capsule.py: two frames with one parent joint): the same
    chain L, offsets tfa and tfb.  Their difference u is the chain with its translations removed
    applied to tfb - tfa ([chain_diff]), so it keeps its length ([chain_zero_norm]) and turns by at
    most |u| sum_i |Delta_i| along the tick ([segment_turn]): the hypothesis [turn] of
    [capsule_closed_loop] holds with S = |u| sum_i |Delta_i| + rho, Delta the tick's joint step. *)

Definition zero_tr (l : Link) : Link := mkLink (lrot l) vzero.

(** sum_i |Delta_i| over the joints of the chain. *)
Fixpoint dsum (L : list Link) (js : list (R * R)) : R :=
  match L, js with
  | _ :: ls, (_, di) :: js' => Rabs di + dsum ls js'
  | _, _ => 0
  end.

Lemma vadd_zero_l (x : V3) : vadd vzero x = x.
Proof. destruct x. unfold vadd, vzero; simpl. f_equal; ring. Qed.

Lemma chain_diff (L : list Link) (tfa tfb : V3) (js : list (R * R)) (t : R) :
  vsub (ppos L tfb js t) (ppos L tfa js t) = ppos (map zero_tr L) (vsub tfb tfa) js t.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[qi di] js]; simpl; try reflexivity.
  rewrite vsub_add, mv_sub, rotz_sub, IH. unfold zero_tr; simpl. rewrite vadd_zero_l. reflexivity.
Qed.

Lemma all_orthogonal_zero (L : list Link) : all_orthogonal L -> all_orthogonal (map zero_tr L).
Proof.
  unfold all_orthogonal. intros H. apply Forall_map. eapply Forall_impl; [|exact H].
  intros l Hl. exact Hl.
Qed.

Lemma chain_zero_norm (L : list Link) (tf : V3) (js : list (R * R)) (t : R) :
  all_orthogonal L -> vnorm (ppos (map zero_tr L) tf js t) = vnorm tf.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[qi di] js] HL; simpl; try reflexivity.
  inversion HL as [|? ? Hl Hls]; subst. unfold zero_tr at 1; simpl.
  rewrite vadd_zero_l, mv_isometry, rotz_isometry by exact Hl. apply IH. exact Hls.
Qed.

Lemma reach_zero (L : list Link) (tf : V3) : reach (map zero_tr L) tf = vnorm tf.
Proof. induction L as [|l ls IH]; simpl; [reflexivity|]. rewrite IH, vnorm_zero. ring. Qed.

Lemma speed_zero (L : list Link) (tf : V3) (js : list (R * R)) :
  speed (map zero_tr L) tf js = vnorm tf * dsum L js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[qi di] js]; simpl; try ring.
  rewrite reach_zero, IH. ring.
Qed.

Theorem segment_turn (L : list Link) (tfa tfb : V3) (js : list (R * R)) (n : V3) :
  all_orthogonal L -> vnorm n <= 1 ->
  Rabs (dot n (vsub (vsub (ppos L tfb js 1) (ppos L tfa js 1)) (vsub (ppos L tfb js 0) (ppos L tfa js 0))))
    <= vnorm (vsub (ppos L tfb js 0) (ppos L tfa js 0)) * dsum L js.
Proof.
  intros HL Hn. rewrite !chain_diff.
  pose proof (all_orthogonal_zero L HL) as H0.
  eapply Rle_trans; [apply cauchy_schwarz|].
  pose proof (chain_lipschitz (map zero_tr L) (vsub tfb tfa) js 1 0 H0) as C.
  rewrite speed_zero, Rminus_0_r, Rabs_R1, Rmult_1_r in C.
  rewrite chain_zero_norm by exact HL.
  pose proof (vnorm_nonneg n). pose proof (vnorm_nonneg (vsub (ppos (map zero_tr L) (vsub tfb tfa) js 1)
                                                          (ppos (map zero_tr L) (vsub tfb tfa) js 0))).
  pose proof (vnorm_nonneg (vsub tfb tfa)).
  apply Rle_trans with (1 * vnorm (vsub (ppos (map zero_tr L) (vsub tfb tfa) js 1)
                                      (ppos (map zero_tr L) (vsub tfb tfa) js 0))); [|lra].
  apply Rmult_le_compat_r; lra.
Qed.

(** So the turn term of one tick: max(t, 1 - t) |n.(u' - u)| + rho <= |u| sum_i |Delta_i| + rho. *)
Corollary turn_from_geometry (L : list Link) (tfa tfb : V3) (js : list (R * R)) (n : V3) (t rho : R) :
  all_orthogonal L -> vnorm n <= 1 -> 0 <= t <= 1 ->
  Rmax t (1 - t) * Rabs (dot n (vsub (vsub (ppos L tfb js 1) (ppos L tfa js 1))
                                     (vsub (ppos L tfb js 0) (ppos L tfa js 0)))) + rho
    <= vnorm (vsub (ppos L tfb js 0) (ppos L tfa js 0)) * dsum L js + rho.
Proof.
  intros HL Hn Ht. pose proof (segment_turn L tfa tfb js n HL Hn) as T.
  assert (HM : Rmax t (1 - t) <= 1) by (apply Rmax_lub; lra).
  assert (HM0 : 0 <= Rmax t (1 - t)) by (eapply Rle_trans; [|apply Rmax_l]; lra).
  pose proof (Rabs_pos (dot n (vsub (vsub (ppos L tfb js 1) (ppos L tfa js 1))
                                    (vsub (ppos L tfb js 0) (ppos L tfa js 0))))).
  nra.
Qed.
