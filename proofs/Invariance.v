(** * Discrete-time invariance of the QP's barrier rows (qpsafe.laws.qp, the monitor's rows).

    A row of the QP, for a planar element with unit normal n (pointing into the prohibited side)
    and signed distance d = b - n.p (positive on the allowed side), is

        n.(J qdot) dt <= gamma (d - m)                                    (the DCBF row)

    and the true motion over one tick is p_{k+1} = p_k + (J qdot_k) dt + w_k, so
    d_{k+1} = d_k - n.(J qdot_k) dt + e_k with e_k = - n.w_k (the per-tick model error; see
    Errors.v for what it must cover).  With |e_k| <= E and gamma m >= E the half-space d >= 0 is
    invariant.

    Theorems: [half_space_invariant] (one row, trajectory form), [rows_invariant] (finitely many
    rows), [keep_in_invariant] (keep-in box, all six faces), [keep_out_invariant] (keep-out box,
    the face of largest signed distance, re-chosen every tick), [joint_limit_invariant]. *)

From Coq Require Import Reals Lra Psatz List.
Import ListNotations.
Open Scope R_scope.

Lemma abs_le_inv (x y : R) : Rabs x <= y -> - y <= x <= y.
Proof. unfold Rabs. destruct (Rcase_abs x); lra. Qed.

Lemma abs_le (x y : R) : - y <= x <= y -> Rabs x <= y.
Proof. unfold Rabs. destruct (Rcase_abs x); lra. Qed.

Ltac split_abs := repeat match goal with H : Rabs _ <= _ |- _ => apply abs_le_inv in H end.

(** ** One row *)

Section OneRow.

Variables gamma m E : R.
Hypothesis gamma_range : 0 <= gamma <= 1.
Hypothesis margin_covers_error : E <= gamma * m.

(** One tick: from d >= 0, the row and |e| <= E give d' >= (1 - gamma) d >= 0. *)
Lemma barrier_step (d a e : R) :
  0 <= d -> a <= gamma * (d - m) -> Rabs e <= E -> (1 - gamma) * d <= d - a + e.
Proof. intros Hd Ha He. apply abs_le_inv in He. nra. Qed.

Lemma barrier_step_nonneg (d a e : R) :
  0 <= d -> a <= gamma * (d - m) -> Rabs e <= E -> 0 <= d - a + e.
Proof.
  intros Hd Ha He. pose proof (barrier_step d a e Hd Ha He). nra.
Qed.

(** Trajectory form: d_{k+1} = d_k - a_k + e_k, the row a_k <= gamma (d_k - m) at every tick,
    |e_k| <= E: d_0 >= 0 implies d_k >= 0 for every k. *)
Theorem half_space_invariant (d a e : nat -> R) :
  (forall k, d (S k) = d k - a k + e k) ->
  (forall k, a k <= gamma * (d k - m)) ->
  (forall k, Rabs (e k) <= E) ->
  0 <= d O -> forall k, 0 <= d k.
Proof.
  intros Hdyn Hrow Herr H0 k. induction k as [|k IH]; [exact H0|].
  rewrite Hdyn. apply barrier_step_nonneg; auto.
Qed.

End OneRow.

(** ** Finitely many rows at once, each with its own gamma, m and E. *)
Theorem rows_invariant {I : Type} (rows : list I) (gamma m E : I -> R) (d a e : I -> nat -> R) :
  (forall j, In j rows -> 0 <= gamma j <= 1 /\ E j <= gamma j * m j) ->
  (forall j k, In j rows -> d j (S k) = d j k - a j k + e j k) ->
  (forall j k, In j rows -> a j k <= gamma j * (d j k - m j)) ->
  (forall j k, In j rows -> Rabs (e j k) <= E j) ->
  (forall j, In j rows -> 0 <= d j O) ->
  forall j k, In j rows -> 0 <= d j k.
Proof.
  intros Hpar Hdyn Hrow Herr H0 j k Hj. destruct (Hpar j Hj) as [Hg HE].
  apply (half_space_invariant (gamma j) (m j) (E j) Hg HE (d j) (a j) (e j));
    auto.
Qed.

(** ** Geometry: points of frame 0, planar elements, boxes *)

Record V3 := mkV3 { vx : R; vy : R; vz : R }.
Definition dot (a b : V3) : R := vx a * vx b + vy a * vy b + vz a * vz b.
Definition vadd (a b : V3) : V3 := mkV3 (vx a + vx b) (vy a + vy b) (vz a + vz b).
Definition vscale (s : R) (a : V3) : V3 := mkV3 (s * vx a) (s * vy a) (s * vz a).

(** A planar element: normal n into the prohibited side, d(p) = b - n.p (qpsafe.fixtures). *)
Record Face := mkFace { normal : V3; offset : R }.
Definition dist (f : Face) (p : V3) : R := offset f - dot (normal f) p.

(** The motion of one tick: p' = p + dt v + w (v = J qdot, w: everything the model misses). *)
Definition step (p v w : V3) (dt : R) : V3 := vadd (vadd p (vscale dt v)) w.

Lemma dist_step f p v w dt :
  dist f (step p v w dt) = dist f p - dt * dot (normal f) v + - dot (normal f) w.
Proof. destruct f as [[nx ny nz] b], p, v, w. unfold dist, step, dot; simpl. ring. Qed.

(** The QP's row for face f at point p with command velocity v. *)
Definition face_row (f : Face) (gamma m dt : R) (p v : V3) : Prop :=
  dt * dot (normal f) v <= gamma * (dist f p - m).

(** One face along a trajectory p_{k+1} = step p_k v_k w_k dt. *)
Theorem face_invariant (f : Face) (gamma m E dt : R) (p v w : nat -> V3) :
  0 <= gamma <= 1 -> E <= gamma * m ->
  (forall k, p (S k) = step (p k) (v k) (w k) dt) ->
  (forall k, face_row f gamma m dt (p k) (v k)) ->
  (forall k, Rabs (dot (normal f) (w k)) <= E) ->
  0 <= dist f (p O) -> forall k, 0 <= dist f (p k).
Proof.
  intros Hg HE Hdyn Hrow Herr H0.
  apply (half_space_invariant gamma m E Hg HE (fun k => dist f (p k))
           (fun k => dt * dot (normal f) (v k)) (fun k => - dot (normal f) (w k))); auto.
  - intros k. simpl. rewrite Hdyn. apply dist_step.
  - intros k. rewrite Rabs_Ropp. auto.
Qed.

(** An axis-aligned box [lo, hi] of frame 0. *)
Record Box := mkBox { lo : V3; hi : V3 }.

Definition ex := mkV3 1 0 0.
Definition ey := mkV3 0 1 0.
Definition ez := mkV3 0 0 1.
Definition vneg (a : V3) : V3 := vscale (-1) a.

(** Keep-in (workspace) faces: outward normals, d = hi - x, x - lo, ... *)
Definition faces_in (b : Box) : list Face :=
  [ mkFace ex (vx (hi b)); mkFace (vneg ex) (- vx (lo b));
    mkFace ey (vy (hi b)); mkFace (vneg ey) (- vy (lo b));
    mkFace ez (vz (hi b)); mkFace (vneg ez) (- vz (lo b)) ].

(** Keep-out faces: inward normals, d = x - hi, lo - x, ... *)
Definition faces_out (b : Box) : list Face :=
  [ mkFace (vneg ex) (- vx (hi b)); mkFace ex (vx (lo b));
    mkFace (vneg ey) (- vy (hi b)); mkFace ey (vy (lo b));
    mkFace (vneg ez) (- vz (hi b)); mkFace ez (vz (lo b)) ].

Definition in_box (b : Box) (p : V3) : Prop :=
  vx (lo b) <= vx p <= vx (hi b) /\ vy (lo b) <= vy p <= vy (hi b) /\
  vz (lo b) <= vz p <= vz (hi b).

(** The interior of a keep-out box: the open box (its surface is allowed). *)
Definition in_open_box (b : Box) (p : V3) : Prop :=
  vx (lo b) < vx p < vx (hi b) /\ vy (lo b) < vy p < vy (hi b) /\
  vz (lo b) < vz p < vz (hi b).

Lemma in_box_faces (b : Box) (p : V3) :
  in_box b p <-> (forall f, In f (faces_in b) -> 0 <= dist f p).
Proof.
  destruct b as [[lx ly lz] [hx hy hz]], p as [x y z].
  unfold in_box, faces_in, dist, dot, vneg, vscale, ex, ey, ez; simpl. split.
  - intros (Hx & Hy & Hz) f Hf.
    repeat destruct Hf as [<-|Hf]; simpl; lra.
  - intros H.
    pose proof (H _ (or_introl eq_refl)) as H1.
    pose proof (H _ (or_intror (or_introl eq_refl))) as H2.
    pose proof (H _ (or_intror (or_intror (or_introl eq_refl)))) as H3.
    pose proof (H _ (or_intror (or_intror (or_intror (or_introl eq_refl))))) as H4.
    pose proof (H _ (or_intror (or_intror (or_intror (or_intror (or_introl eq_refl)))))) as H5.
    pose proof (H _ (or_intror (or_intror (or_intror (or_intror (or_intror (or_introl eq_refl))))))) as H6.
    simpl in *. lra.
Qed.

Lemma out_box_faces (b : Box) (p : V3) :
  ~ in_open_box b p <-> (exists f, In f (faces_out b) /\ 0 <= dist f p).
Proof.
  destruct b as [[lx ly lz] [hx hy hz]], p as [x y z].
  unfold in_open_box, faces_out, dist, dot, vneg, vscale, ex, ey, ez; simpl. split.
  - intros Hn.
    destruct (Rle_lt_dec hx x); [exists (mkFace (mkV3 (-1 * 1) (-1 * 0) (-1 * 0)) (- hx));
      split; [left; reflexivity | simpl; lra] |].
    destruct (Rle_lt_dec x lx); [exists (mkFace (mkV3 1 0 0) lx);
      split; [right; left; reflexivity | simpl; lra] |].
    destruct (Rle_lt_dec hy y); [exists (mkFace (mkV3 (-1 * 0) (-1 * 1) (-1 * 0)) (- hy));
      split; [do 2 right; left; reflexivity | simpl; lra] |].
    destruct (Rle_lt_dec y ly); [exists (mkFace (mkV3 0 1 0) ly);
      split; [do 3 right; left; reflexivity | simpl; lra] |].
    destruct (Rle_lt_dec hz z); [exists (mkFace (mkV3 (-1 * 0) (-1 * 0) (-1 * 1)) (- hz));
      split; [do 4 right; left; reflexivity | simpl; lra] |].
    destruct (Rle_lt_dec z lz); [exists (mkFace (mkV3 0 0 1) lz);
      split; [do 5 right; left; reflexivity | simpl; lra] |].
    exfalso. apply Hn. lra.
  - intros (f & Hf & Hd) Hin.
    repeat destruct Hf as [<-|Hf]; simpl in Hd; lra.
Qed.

(** A per-component bound |w_x|, |w_y|, |w_z| <= E bounds n.w on every axis face. *)
Lemma axis_face_error (f : Face) (b : Box) (w : V3) (E : R) :
  In f (faces_in b) \/ In f (faces_out b) ->
  Rabs (vx w) <= E -> Rabs (vy w) <= E -> Rabs (vz w) <= E ->
  Rabs (dot (normal f) w) <= E.
Proof.
  destruct w as [x y z]. intros Hf Hx Hy Hz. simpl in *.
  unfold dot, vneg, vscale, ex, ey, ez in *.
  destruct Hf as [Hf|Hf]; repeat destruct Hf as [<-|Hf]; try contradiction; simpl;
    split_abs; apply abs_le; split; lra.
Qed.

(** ** The keep-in box: every face's row at every tick keeps p_k in the box. *)
Theorem keep_in_invariant (b : Box) (gamma m E dt : R) (p v w : nat -> V3) :
  0 <= gamma <= 1 -> E <= gamma * m ->
  (forall k, p (S k) = step (p k) (v k) (w k) dt) ->
  (forall f k, In f (faces_in b) -> face_row f gamma m dt (p k) (v k)) ->
  (forall f k, In f (faces_in b) -> Rabs (dot (normal f) (w k)) <= E) ->
  in_box b (p O) -> forall k, in_box b (p k).
Proof.
  intros Hg HE Hdyn Hrow Herr H0 k. apply in_box_faces. intros f Hf.
  apply (face_invariant f gamma m E dt p v w Hg HE Hdyn); auto.
  exact (proj1 (in_box_faces b (p O)) H0 f Hf).
Qed.

(** ** The keep-out box: at every tick the QP keeps one face only — the face of largest signed
    distance [c k], re-chosen every tick. Safety is kept although the face changes. *)
Theorem keep_out_invariant (b : Box) (gamma m E dt : R) (p v w : nat -> V3) (c : nat -> Face) :
  0 <= gamma <= 1 -> E <= gamma * m ->
  (forall k, p (S k) = step (p k) (v k) (w k) dt) ->
  (forall k, In (c k) (faces_out b)) ->
  (forall k f, In f (faces_out b) -> dist f (p k) <= dist (c k) (p k)) ->
  (forall k, face_row (c k) gamma m dt (p k) (v k)) ->
  (forall k, Rabs (dot (normal (c k)) (w k)) <= E) ->
  ~ in_open_box b (p O) -> forall k, ~ in_open_box b (p k).
Proof.
  intros Hg HE Hdyn Hin Hmax Hrow Herr H0 k.
  induction k as [|k IH]; [exact H0|].
  apply out_box_faces in IH. destruct IH as (f & Hf & Hd).
  apply out_box_faces. exists (c k). split; [apply Hin|].
  rewrite Hdyn, dist_step.
  apply (barrier_step_nonneg gamma m E Hg HE).
  - specialize (Hmax k f Hf). lra.
  - apply Hrow.
  - rewrite Rabs_Ropp. apply Herr.
Qed.

(** ** Joint position rows: q_max - q >= 0 (and q - q_min >= 0) under qdot dt <= gamma (q_max - q - m),
    with the tracking error of the joint |delta_k| <= E. *)
Theorem joint_limit_invariant (gamma m E dt qmax : R) (q qd delta : nat -> R) :
  0 <= gamma <= 1 -> E <= gamma * m ->
  (forall k, q (S k) = q k + qd k * dt + delta k) ->
  (forall k, qd k * dt <= gamma * (qmax - q k - m)) ->
  (forall k, Rabs (delta k) <= E) ->
  q O <= qmax -> forall k, q k <= qmax.
Proof.
  intros Hg HE Hdyn Hrow Herr H0 k.
  enough (0 <= qmax - q k) by lra.
  apply (half_space_invariant gamma m E Hg HE (fun k => qmax - q k) (fun k => qd k * dt)
           (fun k => - delta k)); auto.
  - intros j. rewrite Hdyn. ring.
  - intros j. rewrite Rabs_Ropp. auto.
  - simpl. lra.
Qed.

(** ** Between ticks, along the chord

    The theorems above hold at the ticks.  Along the straight chord between two ticks' points the
    face that the keep-out row kept at both ends keeps the whole chord outside the box (d is affine
    in p), and a keep-in box, being convex, contains the chord.  (The arm's real path between
    ticks is an arc, not the chord: its deviation is what E_lin bounds at the tick.) *)
Definition lerp (p p' : V3) (t : R) : V3 := vadd (vscale (1 - t) p) (vscale t p').

Lemma dist_lerp f p p' t : dist f (lerp p p' t) = (1 - t) * dist f p + t * dist f p'.
Proof. destruct f as [[nx ny nz] b], p, p'. unfold dist, lerp, dot, vadd, vscale; simpl. ring. Qed.

Theorem keep_out_chord (b : Box) (f : Face) (p p' : V3) :
  In f (faces_out b) -> 0 <= dist f p -> 0 <= dist f p' ->
  forall t, 0 <= t <= 1 -> ~ in_open_box b (lerp p p' t).
Proof.
  intros Hf H0 H1 t Ht. apply out_box_faces. exists f. split; [exact Hf|].
  rewrite dist_lerp. nra.
Qed.

Theorem keep_in_chord (b : Box) (p p' : V3) :
  in_box b p -> in_box b p' -> forall t, 0 <= t <= 1 -> in_box b (lerp p p' t).
Proof.
  intros H0 H1 t Ht. apply in_box_faces. intros f Hf. rewrite dist_lerp.
  pose proof (proj1 (in_box_faces b p) H0 f Hf). pose proof (proj1 (in_box_faces b p') H1 f Hf). nra.
Qed.
