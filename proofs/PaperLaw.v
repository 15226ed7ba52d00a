(** * The paper's law (Wester et al., eq. 10-12; qpsafe.laws.paper) in discrete time.

    One planar element, the point inside its footprint, alone: with alpha = V_des . v_hat the
    user's approach speed toward it and d its distance, the component of V_cmd toward the element
    is (eq. 10-12, [toward])

        alpha - [0 <= d < d*, alpha >= 0] alpha (1 - sqrt(d/d* )) - [0 <= d < d_c*] s ((d_c* - d)/d_c* )^2

    and one tick of exact kinematic tracking moves d to d - dt . toward ([next]).

    - [slowdown_approach_speed]: in the slow-down zone (d_c* <= d < d* ) the approach speed is
      alpha sqrt(d/d* ), within [0, alpha].
    - [paper_step_safe], [paper_invariant]: (alpha_max dt)^2 <= d* s dt and
      2 (alpha_max dt)^2 <= d* d_c* (with 0 < d_c* <= d* ) keep d >= 0 at every tick.
    - [slowdown_alone_crosses]: without push-back the slow-down alone is crossed in one tick from
      d = (alpha dt)^2 / (4 d* ), for every alpha dt > 0.
    - [counterexample_fast], [counterexample_weak_pushback]: concrete proven crossings when each
      condition is violated (the first with the seated set-up's d*, d_c*, s and 50 Hz).
    - [paper_no_recovery_past_plane]: past the plane (d < 0) eq. 12 adds nothing: d only falls.
    - [paper_edge_wedge_breach]: beside a keep-out box's edge the point is in no face's footprint,
      the law leaves V_des untouched, and one tick goes from outside the box into it. *)

From Coq Require Import Reals Lra Psatz List.
From QPSafe Require Import Invariance.
Import ListNotations.
Open Scope R_scope.

Section OneElement.

Variables ds dc s : R.   (* d* (slowdown_distance), d_c* (pushback_distance), pushback_speed *)

Definition slow_term (alpha d : R) : R :=
  if Rle_dec 0 d then if Rlt_dec d ds then if Rle_dec 0 alpha
    then alpha * (1 - sqrt (d / ds)) else 0 else 0 else 0.

Definition push_term (d : R) : R :=
  if Rle_dec 0 d then if Rlt_dec d dc then s * ((dc - d) / dc) ^ 2 else 0 else 0.

(** The component of V_cmd toward the element (eq. 12, one element). *)
Definition toward (alpha d : R) : R := alpha - slow_term alpha d - push_term d.

(** One tick with exact tracking: d' = d - dt toward. *)
Definition next (dt alpha d : R) : R := d - dt * toward alpha d.

Lemma sqrt_ratio (d : R) : 0 < ds -> 0 <= d ->
  0 <= sqrt (d / ds) /\ sqrt (d / ds) * sqrt (d / ds) * ds = d.
Proof.
  intros Hds Hd. split; [apply sqrt_pos|].
  rewrite sqrt_sqrt; [field; lra|]. unfold Rdiv. apply Rmult_le_pos; [lra|].
  left. apply Rinv_0_lt_compat. lra.
Qed.

Theorem slowdown_approach_speed (alpha d : R) :
  0 <= dc -> 0 < ds -> dc <= d < ds -> 0 <= alpha ->
  toward alpha d = alpha * sqrt (d / ds) /\ 0 <= toward alpha d <= alpha.
Proof.
  intros Hdc Hds Hd Ha.
  assert (Htw : toward alpha d = alpha * sqrt (d / ds)).
  { unfold toward, slow_term, push_term.
    destruct (Rle_dec 0 d); [|lra]. destruct (Rlt_dec d ds); [|lra].
    destruct (Rle_dec 0 alpha); [|lra]. destruct (Rlt_dec d dc); [lra|]. ring. }
  split; [exact Htw|]. rewrite Htw.
  destruct (sqrt_ratio d Hds ltac:(lra)) as [Ht0 Ht].
  set (t := sqrt (d / ds)) in *.
  assert (Ht1 : t <= 1).
  { destruct (Rle_lt_dec t 1) as [|Hgt]; [assumption|].
    assert (1 * 1 < t * t) by (apply Rmult_le_0_lt_compat; lra). nra. }
  split; [apply Rmult_le_pos; lra|]. nra.
Qed.

(** c t <= t^2 d* when c^2 <= d d* (t = sqrt(d/d* )): the slow-down step does not cross. *)
Lemma slow_step_ok (c t : R) : 0 <= c -> 0 <= t -> 0 < ds -> c * c <= t * t * ds * ds ->
  c * t <= t * t * ds.
Proof.
  intros Hc Ht Hds H.
  assert (Hle : c <= t * ds).
  { destruct (Rle_lt_dec c (t * ds)) as [|Hgt]; [assumption|].
    assert (0 <= t * ds) by (apply Rmult_le_pos; lra).
    assert ((t * ds) * (t * ds) < c * c) by (apply Rmult_le_0_lt_compat; lra). nra. }
  replace (t * t * ds) with (t * (t * ds)) by ring.
  rewrite (Rmult_comm c t). apply Rmult_le_compat_l; lra.
Qed.

Theorem paper_step_safe (dt amax alpha d : R) :
  0 < dc <= ds -> 0 <= s -> 0 < dt -> 0 <= amax -> alpha <= amax ->
  (amax * dt) ^ 2 <= ds * (s * dt) -> 2 * (amax * dt) ^ 2 <= ds * dc ->
  0 <= d -> 0 <= next dt alpha d.
Proof.
  intros Hdc Hs Hdt Ham Ha Hpush Hslow Hd.
  assert (Hds : 0 < ds) by lra.
  destruct (sqrt_ratio d Hds Hd) as [Ht0 Ht]. set (t := sqrt (d / ds)) in *.
  assert (Hpt : 0 <= push_term d).
  { unfold push_term. destruct (Rle_dec 0 d); [|lra]. destruct (Rlt_dec d dc); [|lra].
    apply Rmult_le_pos; [lra|]. apply pow2_ge_0. }
  unfold next, toward.
  destruct (Rle_dec 0 alpha) as [Ha0|Ha0].
  2:{ assert (slow_term alpha d = 0).
      { unfold slow_term. destruct (Rle_dec 0 d); [|reflexivity].
        destruct (Rlt_dec d ds); [|reflexivity]. destruct (Rle_dec 0 alpha); [lra|reflexivity]. }
      nra. }
  set (c := alpha * dt).
  assert (Hc0 : 0 <= c) by (unfold c; nra).
  assert (Hcm : c <= amax * dt) by (unfold c; nra).
  assert (Hc2 : c * c <= (amax * dt) ^ 2) by nra.
  destruct (Rlt_dec d ds) as [Hlt|Hge].
  - assert (Hsl : slow_term alpha d = alpha * (1 - t)).
    { unfold slow_term. destruct (Rle_dec 0 d); [|lra]. destruct (Rlt_dec d ds); [|lra].
      destruct (Rle_dec 0 alpha); [reflexivity|lra]. }
    rewrite Hsl.
    replace (d - dt * (alpha - alpha * (1 - t) - push_term d))
      with (d - c * t + dt * push_term d) by (unfold c; ring).
    destruct (Rle_dec (dc / 2) d) as [Hfar|Hnear].
    + (* d >= d_c*/2: the slow-down step alone does not cross *)
      assert (c * t <= t * t * ds) by (apply slow_step_ok; nra).
      nra.
    + (* d < d_c*/2: the push-back outweighs the worst slow-down step, c^2/(4 d* ) *)
      assert (Hpush_val : push_term d = s * ((dc - d) / dc) ^ 2).
      { unfold push_term. destruct (Rle_dec 0 d); [|lra]. destruct (Rlt_dec d dc); [reflexivity|lra]. }
      assert (Hr : (dc - d) / dc >= / 2).
      { apply Rle_ge. apply Rmult_le_reg_r with dc; [lra|].
        unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra. }
      set (r := (dc - d) / dc) in *.
      assert (Hr2 : / 4 <= r ^ 2) by nra.
      assert (Hq : 0 <= (2 * ds * t - c) ^ 2) by apply pow2_ge_0.
      assert (Hpb : c * c <= ds * (s * dt)) by nra.
      rewrite Hpush_val.
      assert (dt * (s * / 4) <= dt * (s * r ^ 2)) by (apply Rmult_le_compat_l; [lra|]; nra).
      (* 4 d* (d - c t) + c^2 = (2 d* t - c)^2 >= 0, and 4 d* dt s / 4 >= c^2 *)
      assert (4 * ds * (d - c * t) + c * c >= 0) by nra.
      assert (4 * ds * (d - c * t + dt * (s * / 4)) >= 0) by nra.
      nra.
  - (* d >= d*: no slow-down; alpha dt <= d* *)
    assert (Hsl : slow_term alpha d = 0).
    { unfold slow_term. destruct (Rle_dec 0 d); [|reflexivity].
      destruct (Rlt_dec d ds); [lra|reflexivity]. }
    rewrite Hsl.
    assert (c <= ds) by nra.
    assert (push_term d = 0).
    { unfold push_term. destruct (Rle_dec 0 d); [|reflexivity]. destruct (Rlt_dec d dc); [lra|reflexivity]. }
    unfold c in *. nra.
Qed.

(** Trajectory form: any approach speeds alpha_k <= alpha_max, d_0 >= 0 -> d_k >= 0. *)
Theorem paper_invariant (dt amax : R) (alpha d : nat -> R) :
  0 < dc <= ds -> 0 <= s -> 0 < dt -> 0 <= amax ->
  (amax * dt) ^ 2 <= ds * (s * dt) -> 2 * (amax * dt) ^ 2 <= ds * dc ->
  (forall k, alpha k <= amax) ->
  (forall k, d (S k) = next dt (alpha k) (d k)) ->
  0 <= d O -> forall k, 0 <= d k.
Proof.
  intros Hdc Hs Hdt Ham Hp Hsl Ha Hdyn H0 k. induction k as [|k IH]; [exact H0|].
  rewrite Hdyn. apply (paper_step_safe dt amax (alpha k) (d k)); auto.
Qed.

(** Without push-back (s = 0, or d_c* below the point), one tick from
    d = (alpha dt)^2 / (4 d* ) crosses the plane, however small alpha dt > 0 is. *)
Theorem slowdown_alone_crosses (dt alpha : R) :
  0 < ds -> 0 < alpha -> 0 < dt ->
  let d := (alpha * dt) ^ 2 / (4 * ds) in
  dc <= d < ds -> next dt alpha d = - d /\ 0 < d.
Proof.
  intros Hds Ha Hdt d Hd.
  assert (Hd0 : 0 < d).
  { unfold d, Rdiv. apply Rmult_lt_0_compat; [apply pow_lt; nra|apply Rinv_0_lt_compat; lra]. }
  assert (Hsq : sqrt (d / ds) = alpha * dt / (2 * ds)).
  { replace (d / ds) with ((alpha * dt / (2 * ds)) ^ 2) by (unfold d; field; lra).
    apply sqrt_pow2. unfold Rdiv. apply Rmult_le_pos; [nra|left; apply Rinv_0_lt_compat; lra]. }
  unfold next, toward, slow_term, push_term.
  destruct (Rle_dec 0 d); [|lra]. destruct (Rlt_dec d ds); [|lra].
  destruct (Rle_dec 0 alpha); [|lra]. destruct (Rlt_dec d dc); [lra|].
  rewrite Hsq. split; [|exact Hd0]. unfold d. field. lra.
Qed.

(** Past the plane (d < 0) eq. 12 adds nothing: V_cmd = V_des, d' = d - alpha dt. *)
Theorem paper_no_recovery_past_plane (dt : R) (alpha d : nat -> R) :
  0 <= dt -> (forall k, 0 <= alpha k) ->
  (forall k, d (S k) = next dt (alpha k) (d k)) ->
  d O < 0 -> forall k, d (S k) <= d k < 0.
Proof.
  intros Hdt Ha Hdyn H0.
  assert (Hstep : forall k, d k < 0 -> d (S k) <= d k).
  { intros k Hk. rewrite Hdyn. unfold next, toward, slow_term, push_term.
    destruct (Rle_dec 0 (d k)); [lra|]. pose proof (Ha k). nra. }
  intros k. induction k as [|k IH].
  - split; [apply Hstep|]; exact H0.
  - destruct IH as [IH1 IH2]. split; [apply Hstep; lra|lra].
Qed.

End OneElement.

(** Violating 2 (alpha dt)^2 <= d* d_c*: the seated set-up (d* = 0.10 m, d_c* = 0.025 m,
    s = 1 m/s, 50 Hz) and alpha = 4 m/s, from d = d_c* = 2.5 cm: d' = -1.5 cm. *)
Theorem counterexample_fast :
  let ds := / 10 in let dc := / 40 in let s := 1 in let dt := / 50 in let alpha := 4 in
  ~ (2 * (alpha * dt) ^ 2 <= ds * dc) /\ next ds dc s dt alpha dc = - (3 / 200).
Proof.
  intros ds dc s dt alpha. unfold ds, dc, s, dt, alpha. split; [lra|].
  assert (Hsq : sqrt (/ 40 / / 10) = / 2).
  { replace (/ 40 / / 10) with ((/ 2) ^ 2) by field. apply sqrt_pow2. lra. }
  unfold next, toward, slow_term, push_term.
  destruct (Rle_dec 0 (/ 40)); [|lra]. destruct (Rlt_dec (/ 40) (/ 10)); [|lra].
  destruct (Rle_dec 0 4); [|lra]. destruct (Rlt_dec (/ 40) (/ 40)); [lra|].
  rewrite Hsq. field.
Qed.

(** Violating (alpha dt)^2 <= d* s dt (weak push-back, s = 1 cm/s), the other condition held:
    d* = 0.10 m, d_c* = 0.025 m, 50 Hz, alpha = 1 m/s, from d = 1 mm: d' < 0. *)
Theorem counterexample_weak_pushback :
  let ds := / 10 in let dc := / 40 in let s := / 100 in let dt := / 50 in let alpha := 1 in
  2 * (alpha * dt) ^ 2 <= ds * dc /\ ~ ((alpha * dt) ^ 2 <= ds * (s * dt)) /\
  next ds dc s dt alpha (/ 1000) < 0.
Proof.
  intros ds dc s dt alpha. unfold ds, dc, s, dt, alpha. split; [lra|]. split; [lra|].
  assert (Hsq : sqrt (/ 1000 / / 10) = / 10).
  { replace (/ 1000 / / 10) with ((/ 10) ^ 2) by field. apply sqrt_pow2. lra. }
  unfold next, toward, slow_term, push_term.
  destruct (Rle_dec 0 (/ 1000)); [|lra]. destruct (Rlt_dec (/ 1000) (/ 10)); [|lra].
  destruct (Rle_dec 0 1); [|lra]. destruct (Rle_dec 0 (/ 1000)); [|lra].
  destruct (Rlt_dec (/ 1000) (/ 40)); [|lra].
  rewrite Hsq. lra.
Qed.

(** ** Beside a keep-out box's edge: no footprint, no law (docs/fixtures.md) *)

Definition inb (l h x : R) : bool :=
  if Rle_dec l x then if Rle_dec x h then true else false else false.

(** A face element of a keep-out box with its footprint (the other two coordinates in the box). *)
Record Elem := mkElem { eface : Face; foot : V3 -> bool }.

Definition box_elems (b : Box) : list Elem :=
  let fx p := andb (inb (vy (lo b)) (vy (hi b)) (vy p)) (inb (vz (lo b)) (vz (hi b)) (vz p)) in
  let fy p := andb (inb (vx (lo b)) (vx (hi b)) (vx p)) (inb (vz (lo b)) (vz (hi b)) (vz p)) in
  let fz p := andb (inb (vx (lo b)) (vx (hi b)) (vx p)) (inb (vy (lo b)) (vy (hi b)) (vy p)) in
  match faces_out b with
  | [f1; f2; f3; f4; f5; f6] =>
      [mkElem f1 fx; mkElem f2 fx; mkElem f3 fy; mkElem f4 fy; mkElem f5 fz; mkElem f6 fz]
  | _ => []
  end.

(** Eq. 12 summed over elements (Sec. II-C: "the velocity reductions ... are added together"):
    V_cmd = V_des + sum_e [p in footprint e] gain_e v_hat_e. *)
Definition paper_vcmd (ds dc s : R) (es : list Elem) (p vdes : V3) : V3 :=
  fold_left (fun acc e =>
    if foot e p then
      let n := normal (eface e) in let d := dist (eface e) p in let alpha := dot n vdes in
      vadd acc (vscale (- slow_term ds alpha d - push_term dc s d) n)
    else acc) es vdes.

Lemma paper_vcmd_no_footprint ds dc s es p vdes :
  (forall e, In e es -> foot e p = false) -> paper_vcmd ds dc s es p vdes = vdes.
Proof.
  unfold paper_vcmd. intros He.
  enough (forall acc, fold_left (fun acc e =>
    if foot e p then
      let n := normal (eface e) in let d := dist (eface e) p in let alpha := dot n vdes in
      vadd acc (vscale (- slow_term ds alpha d - push_term dc s d) n)
    else acc) es acc = acc) as H by apply H.
  induction es as [|e es IH]; intros acc; simpl; [reflexivity|].
  rewrite (He e (or_introl eq_refl)). apply IH. intros; apply He; right; assumption.
Qed.

Theorem paper_edge_wedge_breach :
  let b := mkBox (mkV3 0 0 0) (mkV3 1 1 1) in
  let p := mkV3 (5 / 4) (5 / 4) (1 / 2) in
  let vdes := mkV3 (-1) (-1) 0 in
  forall ds dc s : R,
  ~ in_open_box b p /\
  paper_vcmd ds dc s (box_elems b) p vdes = vdes /\
  in_open_box b (step p (paper_vcmd ds dc s (box_elems b) p vdes) (mkV3 0 0 0) (1 / 2)).
Proof.
  intros b p vdes ds dc s.
  assert (Hv : paper_vcmd ds dc s (box_elems b) p vdes = vdes).
  { apply paper_vcmd_no_footprint. intros e He. simpl in He.
    unfold inb in He.
    repeat destruct He as [<-|He]; simpl; unfold inb;
      repeat (destruct (Rle_dec _ _); simpl; try lra); try reflexivity; contradiction. }
  split; [unfold in_open_box; simpl; lra|]. split; [exact Hv|].
  rewrite Hv. unfold in_open_box, step, vadd, vscale; simpl. lra.
Qed.

(** ** The law's guarantee is on V_cmd; eq. 9 realises something else near a singularity

    A point that one joint moves along (1, 1) (an arm near a singular pose: one reachable
    direction), the plane y = 0 with the allowed side y < 0 (d = -y, v_hat = (0, 1)), and the user
    sliding along the plane, V_des = (2, 0) m/s: alpha = 0, so the law slows nothing and only
    pushes back.  Eq. 9 with damping lambda gives
        qdot = J^T (J J^T + lambda^2 I)^-1 V_cmd,   realised velocity J qdot,
    whose component toward the plane is (V_x + V_y) / (2 + lambda^2): the sideways command is
    turned into an approach.  With the seated set-up's d*, d_c*, s, lambda = 0.005 and 50 Hz, two
    ticks from d = d_c* = 2.5 cm cross the plane. *)

(** Eq. 9 for J = (1, 1)^T: the explicit inverse of J J^T + lambda^2 I = [[1+l2, 1], [1, 1+l2]]. *)
Definition eq9_qdot (lambda vx vy : R) : R :=
  let l2 := lambda ^ 2 in let det := (1 + l2) ^ 2 - 1 in
  1 * (((1 + l2) * vx - vy) / det) + 1 * ((- vx + (1 + l2) * vy) / det).

Lemma eq9_qdot_value (lambda vx vy : R) : 0 < lambda ->
  eq9_qdot lambda vx vy = (vx + vy) / (2 + lambda ^ 2).
Proof.
  intros Hl. unfold eq9_qdot. assert (0 < lambda ^ 2) by (apply pow_lt; lra).
  field. split; nra.
Qed.

(** One tick: V_cmd = V_des + (- slow - push) v_hat, realised J qdot, d' = d - dt (v_hat . J qdot). *)
Definition sliding_next (ds dc s lambda dt vx d : R) : R :=
  let alpha := 0 in
  let vcy := 0 + (- slow_term ds alpha d - push_term dc s d) in
  let qd := eq9_qdot lambda vx vcy in
  d - dt * (1 * qd).

Theorem resolved_rate_turns_sliding_into_crossing :
  let ds := / 10 in let dc := / 40 in let s := 1 in let lambda := / 200 in let dt := / 50 in
  let d1 := sliding_next ds dc s lambda dt 2 dc in
  0 < d1 < dc /\ sliding_next ds dc s lambda dt 2 d1 < 0.
Proof.
  intros ds dc s lambda dt d1.
  assert (Hslow : forall d, slow_term ds 0 d = 0).
  { intros d. unfold slow_term. destruct (Rle_dec 0 d); [|reflexivity].
    destruct (Rlt_dec d ds); [|reflexivity]. destruct (Rle_dec 0 0); [ring|reflexivity]. }
  assert (Hpush0 : push_term dc s dc = 0).
  { unfold push_term. destruct (Rle_dec 0 dc); [|reflexivity]. destruct (Rlt_dec dc dc); [lra|reflexivity]. }
  assert (Hd1 : d1 = / 40 - / 50 * (2 / (2 + (/ 200) ^ 2))).
  { unfold d1, sliding_next. rewrite Hslow, Hpush0, eq9_qdot_value by (unfold lambda; lra).
    unfold dc, dt, lambda. field. }
  assert (Hrange : 0 < d1 < dc) by (rewrite Hd1; unfold dc; split; field_simplify; lra).
  split; [exact Hrange|].
  assert (Hpush1 : push_term dc s d1 = s * ((dc - d1) / dc) ^ 2).
  { unfold push_term. destruct (Rle_dec 0 d1); [|lra]. destruct (Rlt_dec d1 dc); [reflexivity|lra]. }
  unfold sliding_next. rewrite Hslow, Hpush1, eq9_qdot_value by (unfold lambda; lra).
  rewrite Hd1. unfold dc, dt, s, lambda. field_simplify; lra.
Qed.

(** ** Summed reductions: one element's push-back is not slowed by another (breach class "pushed")

    Two facing planes a gap apart along y: element A below (allowed side above it, v_hat_A = -y,
    d_A = y - a) and element B above (allowed side below, v_hat_B = +y, d_B = b - y).  Every
    alpha_e is taken from the same V_des (Sec. II-C), so with V_des = 0 neither slows anything and
    V_cmd_y = push_A(d_A) - push_B(d_B): A's push-back drives the point toward B unchecked by B's
    slow-down. *)
Definition two_planes_next (dc s dt dA dB : R) : R :=
  let vy := push_term dc s dA - push_term dc s dB in dB - dt * vy.

Theorem paper_pushed_across :
  let dc := / 40 in let s := 1 in let dt := / 50 in
  two_planes_next dc s dt 0 (/ 80) = - / 400.
Proof.
  intros dc s dt. unfold two_planes_next, push_term, dc, s, dt.
  destruct (Rle_dec 0 0); [|lra]. destruct (Rlt_dec 0 (/ 40)); [|lra].
  destruct (Rle_dec 0 (/ 80)); [|lra]. destruct (Rlt_dec (/ 80) (/ 40)); [|lra].
  field.
Qed.

(** And the condition that rules it out for two facing planes with V_des = 0: s dt <= d_c*/2. *)
Theorem two_planes_step_safe (dc s dt dA dB : R) :
  0 < dc -> 0 <= s -> 0 <= dt -> s * dt <= dc / 2 -> 0 <= dA -> 0 <= dB ->
  0 <= two_planes_next dc s dt dA dB.
Proof.
  intros Hdc Hs Hdt Hsd HA HB. unfold two_planes_next.
  assert (HpA : push_term dc s dA <= s).
  { unfold push_term. destruct (Rle_dec 0 dA); [|lra]. destruct (Rlt_dec dA dc); [|lra].
    assert (0 <= (dc - dA) / dc <= 1).
    { split; unfold Rdiv.
      - apply Rmult_le_pos; [lra|left; apply Rinv_0_lt_compat; lra].
      - apply Rmult_le_reg_r with dc; [lra|]. rewrite Rmult_assoc, Rinv_l; lra. }
    assert (((dc - dA) / dc) ^ 2 <= 1) by nra. nra. }
  unfold push_term at 2. destruct (Rle_dec 0 dB); [|lra]. destruct (Rlt_dec dB dc).
  - (* B pushes back: r_B = 1 - dB/dc, so s (1 - r_B^2) <= 2 s dB/dc *)
    replace ((dc - dB) / dc) with (1 - dB / dc) by (field; lra).
    assert (Hx : 0 <= dB / dc <= 1).
    { split; unfold Rdiv.
      - apply Rmult_le_pos; [lra|left; apply Rinv_0_lt_compat; lra].
      - apply Rmult_le_reg_r with dc; [lra|]. rewrite Rmult_assoc, Rinv_l; lra. }
    set (x := dB / dc) in *.
    assert (HdB : dB = x * dc) by (unfold x; field; lra).
    rewrite HdB.
    assert (dt * s * (2 * x) <= x * dc) by nra.
    nra.
  - nra.
Qed.
