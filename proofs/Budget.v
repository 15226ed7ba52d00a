(** * The budget guards balls and capsules, and the proven row keeps a point out in closed loop.

    A guarded point is a ball of radius r around a control point (a capsule: the points within r
    of a segment).  The QP's row for it uses m = margin + r on the centre's (segment's) distance
    d: g.qdot.dt <= gamma (d_hat - (margin + r)).

    - [ball_budget_invariant]: with the error budget against the margin alone,
      E_lin + E_grad + E_track + gamma Z <= gamma margin, the ball's clearance d - r stays >= 0:
      the centre stays at least r from the face (Errors.v's [budget_invariant] with m = margin + r
      concludes only d >= 0, the centre).
    - [ball_keep_out_invariant], [ball_outside_open_box]: the same for a keep-out box with its face
      re-chosen every tick (the face of largest signed distance), and every point of the ball is
      then outside the box.
    - [capsule_budget_invariant], [capsule_outside_box]: a capsule, through its segment-to-box
      distance sigma (clearance = sigma - r): sigma stays >= r, and every point nearer than r to
      the segment is outside the (closed) box.
    - [proven_row_floor], [proven_row_progress], [proven_row_never_crosses]: the closed loop of
      QP mode's "qp" branch inside a margin — every tick accepts the proven row with the true d
      (a move away of at least gamma (m - d) when d < m), per-tick error <= E < gamma m: d never
      falls below min(d_0, m - E/gamma) > 0, and climbs back toward m - E/gamma geometrically.
    - [ball_closed_loop]: the two together, in Errors.v's terms (named error hypotheses, percept
      error included): from a start with clearance >= 0 (inside the margin allowed), the ball's
      clearance stays >= min(d_0 - r, margin - E/gamma) >= 0 for all k. *)

From Coq Require Import Reals Lra Psatz List.
From QPSafe Require Import Invariance Errors Sampling.
Import ListNotations.
Open Scope R_scope.

(** ** A ball: the budget against the margin alone *)
Section Ball.

Variables gamma margin r : R.
(** D k: the true distance of the ball's centre to the face; the rest as in Errors.v. *)
Variables D Dpred dhat a a_true : nat -> R.
Variables E_lin E_grad E_track Z : R.

Hypothesis gamma_range : 0 <= gamma <= 1.
Hypothesis linearisation : forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error : forall k, Rabs (a_true k - a k) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
(** The code's row: m = margin + radius. *)
Hypothesis row : forall k, a k <= gamma * (dhat k - (margin + r)).
(** The budget against the margin alone. *)
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin.

Theorem ball_budget_invariant : r <= D O -> forall k, r <= D k.
Proof.
  intros H0 k.
  enough (0 <= D k - r) by lra.
  apply (budget_invariant gamma margin (fun k => D k - r) (fun k => Dpred k - r)
           (fun k => dhat k - r) a a_true E_lin E_grad E_track Z gamma_range); try lra.
  - intros j. replace (Dpred j - r - (D j - r - a_true j)) with (Dpred j - (D j - a_true j)) by ring.
    apply linearisation.
  - exact gradient_error.
  - intros j. replace (D (S j) - r - (Dpred j - r)) with (D (S j) - Dpred j) by ring. apply tracking.
  - intros j. replace (dhat j - r - (D j - r)) with (dhat j - D j) by ring. apply percept.
  - intros j. replace (dhat j - r - margin) with (dhat j - (margin + r)) by ring. apply row.
Qed.

End Ball.

(** ** A ball and a keep-out box, its face re-chosen every tick *)

(** Euclidean norm of a V3, and the max-norm below it. *)
Definition vnorm (a : V3) : R := sqrt (vx a * vx a + vy a * vy a + vz a * vz a).

Lemma ninf_le_vnorm (a : V3) : ninf a <= vnorm a.
Proof.
  unfold ninf, vnorm.
  assert (Hx : Rabs (vx a) <= sqrt (vx a * vx a + vy a * vy a + vz a * vz a)).
  { rewrite <- sqrt_Rsqr_abs. apply sqrt_le_1_alt. unfold Rsqr. nra. }
  assert (Hy : Rabs (vy a) <= sqrt (vx a * vx a + vy a * vy a + vz a * vz a)).
  { rewrite <- sqrt_Rsqr_abs. apply sqrt_le_1_alt. unfold Rsqr. nra. }
  assert (Hz : Rabs (vz a) <= sqrt (vx a * vx a + vy a * vy a + vz a * vz a)).
  { rewrite <- sqrt_Rsqr_abs. apply sqrt_le_1_alt. unfold Rsqr. nra. }
  apply Rmax_lub; [exact Hx|]. apply Rmax_lub; assumption.
Qed.

Theorem ball_keep_out_invariant (b : Box) (gamma margin r E dt : R) (p v w : nat -> V3) (c : nat -> Face) :
  0 <= gamma <= 1 -> E <= gamma * margin ->
  (forall k, p (S k) = step (p k) (v k) (w k) dt) ->
  (forall k, In (c k) (faces_out b)) ->
  (forall k f, In f (faces_out b) -> dist f (p k) <= dist (c k) (p k)) ->
  (forall k, face_row (c k) gamma (margin + r) dt (p k) (v k)) ->
  (forall k, Rabs (dot (normal (c k)) (w k)) <= E) ->
  (exists f, In f (faces_out b) /\ r <= dist f (p O)) ->
  forall k, exists f, In f (faces_out b) /\ r <= dist f (p k).
Proof.
  intros Hg HE Hdyn Hin Hmax Hrow Herr H0 k.
  induction k as [|k IH]; [exact H0|].
  destruct IH as (f & Hf & Hd).
  exists (c k). split; [apply Hin|].
  rewrite Hdyn, dist_step.
  pose proof (Hmax k f Hf) as Hm. pose proof (Hrow k) as Hr. unfold face_row in Hr.
  pose proof (Herr k) as He. rewrite <- Rabs_Ropp in He. apply abs_le_inv in He.
  nra.
Qed.

(** A face at distance >= r from the centre keeps every point of the ball out of the open box. *)
Theorem ball_outside_open_box (b : Box) (f : Face) (p x : V3) (r : R) :
  In f (faces_out b) -> r <= dist f p -> vnorm (vsub x p) <= r -> ~ in_open_box b x.
Proof.
  intros Hf Hd Hx. apply out_box_faces. exists f. split; [exact Hf|].
  pose proof (face_lip f b x p (or_intror Hf)) as L.
  pose proof (ninf_le_vnorm (vsub x p)). apply abs_le_inv in L. lra.
Qed.

(** ** A capsule: the segment-to-box distance *)

(** The Euclidean distance of a point from a box (0 inside): the norm of the excess. *)
Definition excess (lo hi x : R) : R := Rmax (lo - x) (Rmax 0 (x - hi)).
Definition box_dist (b : Box) (x : V3) : R :=
  vnorm (mkV3 (excess (vx (lo b)) (vx (hi b)) (vx x)) (excess (vy (lo b)) (vy (hi b)) (vy x))
              (excess (vz (lo b)) (vz (hi b)) (vz x))).

Lemma excess_le (lo hi x y : R) : lo <= y <= hi -> 0 <= excess lo hi x /\ excess lo hi x <= Rabs (x - y).
Proof.
  intros Hy. unfold excess. split.
  - eapply Rle_trans; [|apply Rmax_r]. apply Rmax_l.
  - apply Rmax_lub; [unfold Rabs; destruct (Rcase_abs _); lra|].
    apply Rmax_lub; unfold Rabs; destruct (Rcase_abs _); lra.
Qed.

(** A point y of the (closed) box is at least box_dist b x from x. *)
Lemma box_dist_le (b : Box) (x y : V3) : in_box b y -> box_dist b x <= vnorm (vsub x y).
Proof.
  intros (Hx & Hy & Hz). unfold box_dist, vnorm, vsub; simpl.
  destruct (excess_le _ _ (vx x) _ Hx) as [Ex0 Ex].
  destruct (excess_le _ _ (vy x) _ Hy) as [Ey0 Ey].
  destruct (excess_le _ _ (vz x) _ Hz) as [Ez0 Ez].
  apply sqrt_le_1_alt.
  pose proof (Rabs_pos (vx x - vx y)). pose proof (Rabs_pos (vy x - vy y)). pose proof (Rabs_pos (vz x - vz y)).
  assert (Sx : Rabs (vx x - vx y) * Rabs (vx x - vx y) = (vx x - vx y) * (vx x - vx y))
    by (let Q := fresh in pose proof (Rsqr_abs (vx x - vx y)) as Q; unfold Rsqr in Q; lra).
  assert (Sy : Rabs (vy x - vy y) * Rabs (vy x - vy y) = (vy x - vy y) * (vy x - vy y))
    by (let Q := fresh in pose proof (Rsqr_abs (vy x - vy y)) as Q; unfold Rsqr in Q; lra).
  assert (Sz : Rabs (vz x - vz y) * Rabs (vz x - vz y) = (vz x - vz y) * (vz x - vz y))
    by (let Q := fresh in pose proof (Rsqr_abs (vz x - vz y)) as Q; unfold Rsqr in Q; lra).
  assert (excess (vx (lo b)) (vx (hi b)) (vx x) * excess (vx (lo b)) (vx (hi b)) (vx x)
          <= Rabs (vx x - vx y) * Rabs (vx x - vx y)) by (apply Rmult_le_compat; lra).
  assert (excess (vy (lo b)) (vy (hi b)) (vy x) * excess (vy (lo b)) (vy (hi b)) (vy x)
          <= Rabs (vy x - vy y) * Rabs (vy x - vy y)) by (apply Rmult_le_compat; lra).
  assert (excess (vz (lo b)) (vz (hi b)) (vz x) * excess (vz (lo b)) (vz (hi b)) (vz x)
          <= Rabs (vz x - vz y) * Rabs (vz x - vz y)) by (apply Rmult_le_compat; lra).
  lra.
Qed.

Section Capsule.

Variables gamma margin r : R.
(** sigma k: the true segment-to-box distance of the capsule's segment at tick k (the rows are
    linearised at the witness and at both ends; their combined model error is named as for a
    point: the linearisation of sigma itself is a hypothesis here, not a consequence of Reach.v). *)
Variables sigma sigma_pred sigma_hat a a_true : nat -> R.
Variables E_lin E_grad E_track Z : R.

Hypothesis gamma_range : 0 <= gamma <= 1.
Hypothesis linearisation : forall k, Rabs (sigma_pred k - (sigma k - a_true k)) <= E_lin.
Hypothesis gradient_error : forall k, Rabs (a_true k - a k) <= E_grad.
Hypothesis tracking : forall k, Rabs (sigma (S k) - sigma_pred k) <= E_track.
Hypothesis percept : forall k, Rabs (sigma_hat k - sigma k) <= Z.
Hypothesis row : forall k, a k <= gamma * (sigma_hat k - (margin + r)).
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin.

(** The capsule's clearance sigma - r stays >= 0. *)
Theorem capsule_budget_invariant : r <= sigma O -> forall k, r <= sigma k.
Proof.
  exact (ball_budget_invariant gamma margin r sigma sigma_pred sigma_hat a a_true E_lin E_grad E_track Z
           gamma_range linearisation gradient_error tracking percept row budget).
Qed.

End Capsule.

(** sigma is the segment's distance: at most the box distance of each point of the segment
    a + t (b - a), t in [0, 1].  Then every point nearer than r to the segment is outside the box. *)
Theorem capsule_outside_box (b : Box) (sa sb : V3) (sigma r : R) :
  r <= sigma ->
  (forall t, 0 <= t <= 1 -> sigma <= box_dist b (lerp sa sb t)) ->
  forall t y, 0 <= t <= 1 -> vnorm (vsub (lerp sa sb t) y) < r -> ~ in_box b y.
Proof.
  intros Hr Hs t y Ht Hy Hin.
  pose proof (box_dist_le b (lerp sa sb t) y Hin). pose proof (Hs t Ht). lra.
Qed.

(** ** The proven row in closed loop (QP mode's "qp" branch inside a margin)

    d (S k) = d k - a k + e k, the row with the true d at every tick a k <= gamma (d k - m), inside
    the margin (d < m: a move away by at least gamma (m - d)) and outside it alike, |e k| <= E. *)
Section ProvenRow.

Variables gamma m E : R.
Variables d a e : nat -> R.
Hypothesis gamma_pos : 0 < gamma <= 1.
Hypothesis dynamics : forall k, d (S k) = d k - a k + e k.
Hypothesis proven_row : forall k, a k <= gamma * (d k - m).
Hypothesis error : forall k, Rabs (e k) <= E.

(** The floor: L = m - E/gamma. *)
Definition floor_level : R := m - E / gamma.

Lemma proven_row_step (k : nat) : d (S k) - floor_level >= (1 - gamma) * (d k - floor_level).
Proof.
  unfold floor_level. rewrite dynamics. pose proof (proven_row k). pose proof (error k) as He.
  apply abs_le_inv in He.
  assert (gamma * (E / gamma) = E) by (field; lra).
  nra.
Qed.

(** From a start at or above the floor, d never falls below it. *)
Theorem proven_row_floor : floor_level <= d O -> forall k, floor_level <= d k.
Proof.
  intros H0 k. induction k as [|k IH]; [exact H0|].
  pose proof (proven_row_step k). assert (0 <= (1 - gamma) * (d k - floor_level)) by (apply Rmult_le_pos; lra).
  lra.
Qed.

(** Progress from any start: d k - L >= (1 - gamma)^k (d 0 - L). *)
Theorem proven_row_progress : forall k, (1 - gamma) ^ k * (d O - floor_level) <= d k - floor_level.
Proof.
  induction k as [|k IH]; [simpl; lra|].
  pose proof (proven_row_step k).
  assert ((1 - gamma) * ((1 - gamma) ^ k * (d O - floor_level)) <= (1 - gamma) * (d k - floor_level))
    by (apply Rmult_le_compat_l; lra).
  simpl. lra.
Qed.

Lemma pow_le_one (x : R) (k : nat) : 0 <= x <= 1 -> x ^ k <= 1.
Proof.
  intros Hx. induction k as [|k IH]; simpl; [lra|].
  assert (0 <= x ^ k) by (apply pow_le; lra). nra.
Qed.

(** Never across the face: from d 0 >= 0 and E <= gamma m, d k >= min(d 0, L) >= 0 for every k
    (L > 0 when E < gamma m). *)
Theorem proven_row_never_crosses :
  0 <= d O -> E <= gamma * m -> forall k, 0 <= Rmin (d O) floor_level /\ Rmin (d O) floor_level <= d k.
Proof.
  intros H0 HE k.
  assert (HL : 0 <= floor_level).
  { unfold floor_level. assert (E / gamma <= m).
    { apply Rmult_le_reg_l with gamma; [lra|]. replace (gamma * (E / gamma)) with E by (field; lra). lra. }
    lra. }
  split; [apply Rmin_glb; lra|].
  pose proof (proven_row_progress k) as P.
  assert (Hp : 0 <= (1 - gamma) ^ k <= 1).
  { split; [apply pow_le; lra|]. apply pow_le_one; lra. }
  destruct (Rle_dec floor_level (d O)) as [Hge|Hlt].
  - rewrite Rmin_right by lra. assert (0 <= (1 - gamma) ^ k * (d O - floor_level)) by (apply Rmult_le_pos; lra).
    lra.
  - rewrite Rmin_left by lra.
    assert ((d O - floor_level) <= (1 - gamma) ^ k * (d O - floor_level)) by nra.
    lra.
Qed.

End ProvenRow.

(** ** The ball in closed loop with Errors.v's named errors

    Every tick accepts the proven row with m = margin + r on the perceived d (inside the margin
    too); the errors are the named hypotheses of Errors.v; the budget is against the margin.  From
    a start with clearance D 0 - r >= 0 (inside the margin allowed) the ball's clearance stays
    >= min(D 0 - r, margin - Etot/gamma) >= 0. *)
Section BallClosedLoop.

Variables gamma margin r : R.
Variables D Dpred dhat a a_true : nat -> R.
Variables E_lin E_grad E_track Z : R.
Hypothesis gamma_pos : 0 < gamma <= 1.
Hypothesis linearisation : forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error : forall k, Rabs (a_true k - a k) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
Hypothesis row : forall k, a k <= gamma * (dhat k - (margin + r)).
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin.

Theorem ball_closed_loop : r <= D O -> forall k,
  0 <= Rmin (D O - r) (margin - (E_lin + E_grad + E_track + gamma * Z) / gamma) /\
  Rmin (D O - r) (margin - (E_lin + E_grad + E_track + gamma * Z) / gamma) <= D k - r.
Proof.
  intros H0 k.
  set (Et := E_lin + E_grad + E_track + gamma * Z).
  (* the clearance c = D - r obeys c' = c - a' + e' with a' = the row's exact part, |e'| <= Et - gamma Z *)
  set (c := fun k => D k - r).
  set (a' := fun k => a k + gamma * (D k - dhat k)).
  set (e' := fun k => (D (S k) - Dpred k) + (Dpred k - (D k - a_true k)) + (a k - a_true k)
                      + gamma * (D k - dhat k)).
  assert (Hdyn : forall k, c (S k) = c k - a' k + e' k) by (intros j; unfold c, a', e'; ring).
  assert (Hrow : forall k, a' k <= gamma * (c k - margin)).
  { intros j. unfold a', c. pose proof (row j). nra. }
  assert (Herr : forall k, Rabs (e' k) <= Et).
  { intros j. unfold e', Et.
    pose proof (linearisation j) as H1. pose proof (gradient_error j) as H2.
    pose proof (tracking j) as H3. pose proof (percept j) as H4.
    apply abs_le_inv in H1, H2, H3, H4.
    assert (- (gamma * Z) <= gamma * (D j - dhat j) <= gamma * Z) by (split; nra).
    apply abs_le. split; lra. }
  assert (HE : Et <= gamma * margin) by exact budget.
  pose proof (proven_row_never_crosses gamma margin Et c a' e' gamma_pos Hdyn Hrow Herr
                ltac:(unfold c; lra) HE k) as H.
  unfold floor_level, c in H. exact H.
Qed.

End BallClosedLoop.
